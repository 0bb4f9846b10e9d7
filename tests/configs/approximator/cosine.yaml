# A user's approximator, outside nnaug: `nnaug --config-dir tests/configs approximator=cosine` (tests/ on PYTHONPATH)
_target_: my_approximator.CosineFeatures
n_features: 24
bandwidth: 2.0
seed: ${seed}
