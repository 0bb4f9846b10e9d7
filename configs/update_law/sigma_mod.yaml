# sigma-modification (31): dtheta/dt = -gamma (y_ad rho_f + sigma theta).
_target_: nnaug.update_laws.SigmaModification
gamma: 100.0         # Gamma_W
gamma_v: null        # Gamma_V of the hidden layer (shl); null: same as gamma
sigma: 0.5
integrator: exact    # exact sampling (stable for any gain) | euler (a real-time implementation)
