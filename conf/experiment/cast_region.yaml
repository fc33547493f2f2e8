# @package _global_
# CAST's own setting (model §15): region sensing (model §11, SPATS's squares of sides
# 1, 2, 4; mu_s = 16, sigma2 = 1) with travel timing (2 cells per time unit, sense time
# 1), 8 x 8, k = 3, J = 2, T = 48 (region NATS runs at about 1/8 of the pyramid's rate
# per cell at 8 x 8 and CAST at about 1/30 of NATS: 16 x 16 would take hours). NATS with the travel weight alpha in
# {0, 0.1, 0.3, 1} here; CAST's lambda sweep, its ablations and rnd are the same
# experiment's other cells, run into the same folder (bash sweeps/cast_cost.sh region).
# docs/results/cast.md.
defaults:
  - _sweep
  - override /sensing: region
  - _self_

grid:
  n1: 8
  n2: 8
sensing:
  sides: [1, 2, 4]
k: 3
J: 2
T: 48
trials: 200
mu_s: 16.0
noise:
  sigma2: 1.0
sim:
  speed: 2.0
  sense_time: 1.0
aggregate:
  kind: cost
  title: "cast_region: region sensing 8 x 8, k=3, J=2, speed 2"

hydra:
  sweep:
    dir: multirun/cast_region
  sweeper:
    params:
      policy: nats
      reward.alpha: 0,0.1,0.3,1
