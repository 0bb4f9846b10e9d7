# sigma-modification (31): dW/dt = -gamma (y_ad phi_f + sigma W).
_target_: nnaug.update_laws.SigmaModification
gamma: 100.0
sigma: 0.5
integrator: exact   # exact sampling (stable for any gain) | euler (a real-time implementation)
