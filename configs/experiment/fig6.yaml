# @package _global_
# Fig. 6: 20 deg square-wave command with stiction; lead controller omega_n = 3 (eq. 57).
defaults:
  - override /controller: lead
sim:
  t_final: 30.0
scenario:
  _target_: nnaug.scenario.Scenario
  command:
    _target_: nnaug.signals.SquareWave
    high: ${deg:20}
    low: 0.0
    period: 10.0
  disturbance:
    _target_: nnaug.signals.Constant
    value: 0.0
  linear_on: 0.0
  adaptive_windows: [[0.0, 30.0]]
  phases:
    all: [0.0, 30.0]
    last_period: [20.0, 30.0]
    settled: [[4.0, 5.0], [9.0, 10.0], [14.0, 15.0], [19.0, 20.0], [24.0, 25.0], [29.0, 30.0]]
name: fig6
metrics:
  frequencies: [16.0]   # rad/s, amplitude of y reported per phase
  summary: [[all, rms_y_ynom], [settled, rms_y_yc]]   # the figures the paper's claims on it compare with the linear controller alone
