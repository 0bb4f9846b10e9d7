# Three-disk torsional pendulum, eq. (53); J is the paper's 0.103 corrected to K_vt/K_a (design.md §2).
_target_: nnaug.plant.TorsionalPendulum
J: 0.010381          # inertia of each disk (kg m^2); a list of 3 sets them one by one
K: 2.6574            # shaft stiffness (N m/rad), first mode at 16 rad/s
B: 0.0018540         # viscous damping of each disk (N m s/rad)
K_vt: 0.42           # control voltage to torque (N m/V)
K_d: 0.05            # disturbance voltage to torque (N m/V)
coulomb: 0.006       # sliding friction on disk 3 (N m); with stiction, the lead alone ends a 20° step ~4° short (fig6)
stiction: 0.008      # static friction on disk 3 (N m), >= coulomb; the paper gives no levels
output_disk: 3       # regulated output: 3 (collocated) or 2
integrator: rk4      # rk4 | zoh
