# @package _global_
# fig7's timeline on the two-mass-spring system of tests/my_plant.py: disturbance rejection, then tracking.
defaults:
  - fig7
  - override /plant: two_mass
  - _self_
name: two_mass
model:             # the rigid body: y_m/u = K_n/(s(s + c)), K_n = K_u/(m1 + m2), c = b/m
  K_n: 5.0
  c: 0.5
controller:        # lead (57) for omega_n = 5, zeta = 0.8 on the model: K1 = 25/K_n, b1 = c
  K1: 5.0
  a1: 8.0
  b1: 0.5
features:
  scale_x_m: [0.5, 3.0]
  scale_y: 0.5
