# @package _global_
# Moving targets (model §16, docs/results/moving.md): targets walk at world.move_rate
# steps per time unit (Poisson, at most world.max_steps = 3 between events, 4-neighbour
# moves, no two on a cell); static beliefs (nats), the forgetting belief (nats with
# sbl.forget = 16: docs/results/moving.md gives the command and the choice of tau) and
# the tracking one (nats_track), with rnd and point, scored by OSPA (cutoff 3 cells)
# and the located fraction. k and move_rate are traced: one program per policy.
defaults:
  - _sweep
  - _self_

J: 4
T: 256
trials: 100
report_T: [64, 128, 192, 256]
world:
  motion: walk
aggregate:
  kind: curves
  threshold: 0.5
  title: "moving targets: 16x16, J=4, T=256"

hydra:
  sweep:
    dir: multirun/moving_targets
  sweeper:
    params:
      policy: nats,nats_track,rnd,point
      k: 1,3
      world.move_rate: 0,0.01,0.03,0.1
