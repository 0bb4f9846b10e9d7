# @package _global_
# Fig. 7: disturbance rejection, then tracking; lead controller omega_n = 5, eq. (60) disturbance.
defaults:
  - override /controller: lead_wn5
sim:
  t_final: 45.0
scenario:
  _target_: nnaug.scenario.Scenario
  command:
    _target_: nnaug.signals.SquareWave
    high: ${deg:20}
    low: ${deg:-20}
    period: 5.0
    start: 22.0
    before: 0.0
  disturbance:
    _target_: nnaug.signals.Piecewise
    signals:
      - _target_: nnaug.signals.SumOfSines
        amplitude: 0.7
        frequencies: [15.7]
      - _target_: nnaug.signals.SumOfSines
        amplitude: 0.4
        frequencies: [1.0, 3.0, 15.7, 27.7]
    breaks: [22.0]
  linear_on: 7.0
  adaptive_windows: [[14.0, 22.0], [29.0, 45.0]]
  phases:
    open_loop: [0.0, 7.0]
    lead_rejection: [7.0, 14.0]
    adaptive_rejection: [14.0, 22.0]
    rejection_settled: [18.0, 22.0]
    lead_tracking: [22.0, 29.0]
    adaptive_tracking: [29.0, 45.0]
    last_8s: [37.0, 45.0]
name: fig7
metrics:
  frequencies: [15.7]   # rad/s, amplitude of y reported per phase
  summary: [[rejection_settled, amp_y@15.7], [last_8s, rms_y_ynom]]   # the figures the paper's claims on it compare with the linear controller alone
