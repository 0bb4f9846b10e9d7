# @package _global_
# Fig. 12: non-collocated control of the middle disk (r = 4) on fig7's timeline, command and disturbance. The true
# plant's bottom disk is 1.5x heavier; the model (rigid top shaft, equal disks) knows neither. LQG linear controller;
# Gamma_W = 100, sigma = 0.5 and the 78-neuron RBF as in the paper.
defaults:
  - fig7
  - override /model: middle_disk
  - override /controller: lqg
  - override /compensator: designed
  - override /spr: designed
  - _self_
name: fig12
plant:
  J: [0.010381, 0.010381, 0.015572]  # J3 = 1.5 J
  output_disk: 2
checks:
  r: 4               # the checks use the model's D_m(s) as error base when compensator.model is set
compensator:
  # error dynamics D_m D_dc + N_dc: with s^r the 1/s^4 chain is far from the model below its 19.6 rad/s mode, and no
  # choice of poles keeps the loop with W = 0 stable on the true plant while following y_m
  model: ${model}
  # 8 poles (n_dc = 4: nu_dc strictly proper, rolling off the unmodelled 27 rad/s mode), geometric from 15 to 55 rad/s:
  # faster than the LQG loop (~3 rad/s) and the flexible modes, with the loop at W = 0 stable on the true plant
  # (sampled, J3 = 1.3 ... 1.8 J); T(s) has the three slowest roots of P'(s), -16.1, -19.7, -24.0
  poles: [-15.0, -18.06, -21.74, -26.18, -31.52, -37.94, -45.68, -55.0]
  k: 15355.0          # the paper's 40 times D_r / D_r(55) = 5178 / 13.49: the same training-signal gain in volts
features:
  n_u: 2              # n_1 - r = 6 - 4 (eq. 18), with n_y = n_1 = 6
  scale_x_m: [0.5, 2.0, 0.1, 1.5]  # estimated maxima of [theta_2, dtheta_2, twist, dtwist] (rad, rad/s)
