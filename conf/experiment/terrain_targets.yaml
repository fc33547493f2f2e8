# @package _global_
# The paper's six-target field case in simulation: 510 m x 510 m (17 x 17 cells of 30 m,
# generated terrain with 21 m relief), six targets, two agents, travel timing at 1 m per
# time unit, fitted depth-aware noise: targets located against the travel budget per
# agent, for NATS, NATS ignoring the depth noise (nats_flat) and NATS-exact; exhaustive
# search (point) has no travel term, so it is not swept over alpha (a setting nothing in a
# cell reads is refused): sweeps/terrain_targets.sh runs it once beside, with
# `policy=point reward.alpha=0`, and the figure draws it in every panel. The paper runs
# alpha = 1; under model §4's score -L/mean(L) - alpha * dist/mean(dist) the error term
# spans only about 0.15 of its mean across the actions of a 17 x 17 grid while the
# travel term spans about 1.8, so alpha = 1 pins the agents near their start: the sweep
# shows alpha = 0.1, 0.3 and 1 side by side (README, "The field").
defaults:
  - _sweep
  - override /noise: fitted
  - _self_

k: 6
J: 2
T: 256
trials: 100
grid:
  n1: 17
  n2: 17
  cell_size: 30.0
noise:
  samples: data/detector_samples_field.csv
terrain:
  kind: generated
  seed: 0
reward:
  alpha: 1.0
sim:
  speed: 1.0
  sense_time: 10.0
  jitter: 0.1
aggregate:
  kind: budget
  title: "510 m x 510 m terrain, k=6, J=2: targets located by travel budget"

hydra:
  sweep:
    dir: multirun/terrain_targets
  sweeper:
    params:
      policy: nats,nats_flat,nats_exact
      reward.alpha: 0.1,0.3,1
