# Lead compensator (57): u_lc = K1 (s + b1)/(s + a1) (y_c - y); omega_n = 3, zeta = 0.8 on the model.
_target_: nnaug.linear.lead_controller
K1: 0.67
a1: 4.8
b1: 0.1786
