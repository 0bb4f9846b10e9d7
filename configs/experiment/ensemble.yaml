# @package _global_
# A Monte-Carlo plant ensemble on fig7 (docs/batches.md): 256 members, each its own uniform draw of disk 3's
# inertia and the shaft stiffness within +-30 % and of both friction levels within +-50 % (one factor on the two,
# which keeps stiction >= coulomb); zip mode pairs the draws member by member, and the linear controller alone
# runs for every member, so that metrics.json has the robustness summary and plots/ensemble.png the envelopes.
defaults:
  - fig7
  - _self_
name: ensemble
sim:
  record_every: 10     # 100 Hz recording: 2 x 256 members x 4500 samples (221 MB written, 0.76 GB peak memory)
batch:
  mode: zip            # a Monte-Carlo ensemble: member b has the b-th draw of every key
  values:
    plant.J3_scale: uniform(0.7, 1.3, 256)
    plant.K: uniform(1.86018, 3.45462, 256)       # 2.6574 N m/rad +-30 %
    plant.friction_scale: uniform(0.5, 1.5, 256)  # coulomb 0.006 and stiction 0.008 N m, +-50 %
baseline: true
sinks:
  tensorboard:         # 256 members: scalars at 4 Hz, weight histograms once a second
    every: 0.25
    weights_every: 1.0
