# sigma-modification with a dead zone on y_ad (tests/my_update_law.py).
_target_: my_update_law.DeadZone
gamma: 100.0
sigma: 0.5
dead_zone: 0.02    # rad
