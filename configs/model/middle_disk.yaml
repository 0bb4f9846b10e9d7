# Plant model of the middle disk (Fig. 12): eq. (53) with the shaft between disks 1 and 2 rigid and three
# equal disks (it does not know an increased J3 of the true plant); r = 4, state [theta_2, dtheta_2, twist, dtwist].
_target_: nnaug.linear.middle_disk_model
J: 0.010381          # inertia of each disk (kg m^2), as the plant's nominal J
K: 2.6574            # shaft stiffness (N m/rad)
B: 0.0018540         # viscous damping of each disk (N m s/rad)
K_vt: 0.42           # control voltage to torque (N m/V)
