# Lead compensator (57) for the Fig. 7 bandwidth: omega_n = 5, zeta = 0.8 on the model (K1 = 25/13.49, a1 = 8).
_target_: nnaug.linear.lead_controller
K1: 1.853
a1: 8.0
b1: 0.1786
