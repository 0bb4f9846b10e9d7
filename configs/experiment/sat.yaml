# @package _global_
# Figs. 8-11: control limit with and without hedging: `nnaug experiment=sat hedge.enabled=true|false`.
# y_c = 0 and V_d = 0.5 (sin t + sin 3t + sin 12t + sin 15.7t + sin 27.7t); lead of Fig. 7 (omega_n = 5).
name: sat
sim:
  t_final: 60.0
controller:
  K1: 1.853
  a1: 8.0
actuator:
  limit: 0.3
hedge:
  enabled: true
scenario:
  _target_: nnaug.scenario.Scenario
  command:
    _target_: nnaug.signals.Constant
    value: 0.0
  disturbance:
    _target_: nnaug.signals.SumOfSines
    amplitude: 0.5
    frequencies: [1.0, 3.0, 12.0, 15.7, 27.7]
  linear_on: 0.0
  adaptive_windows: [[0.0, 60.0]]
  phases:
    all: [0.0, 60.0]
    last_20s: [40.0, 60.0]
metrics:
  frequencies: [1.0, 15.7]
