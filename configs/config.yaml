# nnaug: a linear controller augmented with an adaptive element (Calise, Yang & Craig 2004).
# Every key can be overridden on the command line, e.g. `nnaug experiment=fig6 adaptive.enabled=false`.
defaults:
  - plant: torsional
  - model: collocated
  - controller: lead
  - compensator: collocated
  - spr: first_order
  - features: delayed_io
  - approximator: rbf
  - update_law: sigma_mod
  - _self_
  - experiment: fig7

name: run           # set by each experiment; names the run directory
seed: 0

sim:
  dt: 0.001          # sample time of the whole loop (s)
  t_final: 45.0      # length of the run (s)
  dtype: float64     # float64 | float32
  device: cpu
  threads: 1         # torch intra-op threads; 1 is fastest for a single run

adaptive:
  enabled: true      # false: the linear controller alone, no u_ad at all
  realign: true      # at switch-on, model state := [y, 0], compensator and filter at rest

baseline: true       # with the adaptive element on, also run the linear controller alone for comparison
metrics:
  frequencies: []    # rad/s: amplitude of y at each, per phase

tensorboard:
  every: 0.01        # seconds of simulated time between logged scalars

hydra:
  run:
    dir: runs/${name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
