# @package _global_
# Cost-aware lookahead (model §15): the paper's 16 x 16 cell, k = 5, J = 4, with travel
# timing (2 cells per time unit, sense time 1), T = 256. NATS with the travel weight
# alpha in {0, 0.1, 0.3, 1} here; CAST with lambda = reward.cost in {0.1, 0.3, 1} and
# rnd are the same experiment's other cells, run into the same folder (the same
# seeds: trial i of every cell sees the same world, for aggregate --paired):
#   nats-sim experiment=cast_cost
#   nats-sim experiment=cast_cost policy=cast reward.alpha=0 reward.cost=0.1,0.3,1
#   nats-sim experiment=cast_cost policy=rnd reward.alpha=0
# Full recovery against simulated time, and the time and metres to 0.5 and 0.7
# (aggregate kind=cost: cost.csv, recovery_time.csv). docs/results/cast.md.
defaults:
  - _sweep
  - _self_

k: 5
J: 4
T: 256
trials: 200
sim:
  speed: 2.0
  sense_time: 1.0
aggregate:
  kind: cost
  title: "cast_cost: 16 x 16, k=5, J=4, speed 2"

hydra:
  sweep:
    dir: multirun/cast_cost
  sweeper:
    params:
      policy: nats
      reward.alpha: 0,0.1,0.3,1
