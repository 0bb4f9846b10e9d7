# Single-hidden-layer network nu_ad = W^T sigma(V^T eta), both layers adapted (Hovakimyan et al. 2002).
_target_: nnaug.approximators.SingleHiddenLayer
n_hidden: 10
activation: sigmoid  # sigmoid | tanh
slope: 1.0           # activation potential a
bias_unit: 1.0       # constant hidden output b_w
init_scale: 0.5      # V(0) uniform on [-init_scale, init_scale]; W(0) = 0
seed: ${seed}
