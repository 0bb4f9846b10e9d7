# @package _global_
# Fig. 6 comparison: the scenario of fig6 under the lead/lag with integral action, no adaptive element.
# K_i = 1.5 (design); the paper's second run: `nnaug experiment=fig6_integral controller.K_i=2.5`.
defaults:
  - fig6
  - override /controller: integral
  - _self_
name: fig6_integral
adaptive:
  enabled: false
