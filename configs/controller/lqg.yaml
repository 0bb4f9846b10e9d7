# LQG controller designed on the plant model with control.lqr and control.lqe, fed with e = y_c - y.
_target_: nnaug.linear.lqg_controller
model: ${model}      # the configured plant model (instantiated by Hydra)
q_y: 30.0            # LQR weight on y_m^2
q_dy: 30.0           # LQR weight on (dy_m/dt)^2
rho: 1.0             # LQR weight on u^2
w: 1.0               # Kalman: intensity of the process noise entering with the control (G = B_m)
v: 1.0               # Kalman: intensity of the measurement noise
