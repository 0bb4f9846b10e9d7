# A two-mass-spring system with Coulomb friction on the driven mass (tests/my_plant.py).
_target_: my_plant.TwoMassSpring
m1: 1.0
m2: 1.0
k: 200.0       # N/m: the flexible mode at 20 rad/s
b: 0.5
K_u: 10.0
K_d: 5.0
coulomb: 0.5   # N
