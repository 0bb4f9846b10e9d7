# Gaussian RBF network (59): phi_k = exp(-|eta - c_k|^2 / (2 sigma_k)).
_target_: nnaug.approximators.GaussianRBF
n_centers: 78
width: 2.2360679775  # sigma_k = sqrt(5)
grid_levels: 5       # levels on [-1, 1] per normalised coordinate
placement: random    # random: each coordinate drawn from the levels (paper) | grid: distinct grid points
seed: ${seed}
