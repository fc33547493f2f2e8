# @package _global_
# The paper's six-target field case in simulation: 510 m x 510 m (17 x 17 cells of 30 m),
# six targets, two agents, alpha = 1, fitted depth-aware noise: targets located against
# the travel budget per agent.
defaults:
  - _sweep
  - override /noise: fitted
  - _self_

k: 6
J: 2
T: 256
trials: 50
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
  title: "510 m x 510 m terrain, k=6, J=2, alpha=1"

hydra:
  sweep:
    dir: multirun/terrain_targets
  sweeper:
    params:
      policy: nats,nats_flat,point
