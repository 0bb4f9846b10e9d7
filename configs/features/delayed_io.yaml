# Delayed input/output window (18): eta = [1, x_m, u(t-dt), u(t-dt-d), ..., y(t), y(t-d), ...], each over its estimated maximum.
_target_: nnaug.features.DelayedIO
n_u: 3               # delayed samples of u
n_y: 6               # delayed samples of y
delay: 0.1           # d (s), a multiple of sim.dt
scale_x_m: [0.5, 3.0]  # estimated maxima of the model state (rad, rad/s)
scale_u: 1.0         # estimated maximum of u (V)
scale_y: 0.5         # estimated maximum of y (rad)
bias: true
