# The delayed I/O window (18) and three samples of the model error (tests/my_features.py).
defaults:
  - delayed_io
  - _self_
_target_: my_features.WithModelError
n_e: 3
scale_e: 0.05   # rad
