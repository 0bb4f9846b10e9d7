# Lead/lag with integral action (Fig. 6 comparison): u_lc = K1 (s + b1)/(s + a1) (1 + K_i/s) e.
# K1, a1 put the crossover at 2.5 rad/s with a 55.6 deg phase margin on the model (55) for K_i = 1.5.
_target_: nnaug.linear.integral_controller
K1: 6.6282
a1: 41.635
b1: 0.1786           # = c, cancels the model pole as the lead (57)
K_i: 1.5             # integral gain (the PI zero, rad/s); the paper also runs 2.5
