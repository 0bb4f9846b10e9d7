# e-modification: dtheta/dt = -gamma (y_ad rho_f + sigma |y_ad| theta).
_target_: nnaug.update_laws.EModification
gamma: 100.0
gamma_v: null
sigma: 20.0          # 1/rad: sigma |y_ad| matches sigma-mod's 0.5 at |y_ad| = 0.025 rad
integrator: exact
