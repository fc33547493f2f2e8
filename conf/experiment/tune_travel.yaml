# @package _global_
# A study that searches. Optuna (hydra/sweeper=optuna, the `optuna` extra)
# tunes NATS's travel settings reward.alpha and reward.radius on the six-target terrain
# field of terrain_targets (510 m x 510 m, 17 x 17 cells of 30 m, k = 6, J = 2, T = 256,
# fitted noise, travel at 1 m per time unit), maximising the targets located within a
# travel budget of 1000 m per agent (objective.metric / objective.at: the app returns
# it). Each batch of n_jobs proposals goes to the batched launcher as one launch: one
# program (the proposals differ only in alpha and radius, traced numbers), so the whole
# study compiles once. Hand-picked values (terrain_targets, docs/results/field.md) at
# 1000 m: alpha 0.1 -> 2.68, 0.3 -> 5.00, 1 -> 0.71 targets (radius: none).
defaults:
  - _sweep
  - override /noise: fitted
  - override /hydra/sweeper: optuna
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
  alpha: 0.3
sim:
  speed: 1.0
  sense_time: 10.0
  jitter: 0.1
objective:
  metric: found_by_budget
  at: 1000.0
aggregate:
  kind: budget
  title: "tune_travel: NATS, 510 m x 510 m terrain, k=6, J=2"

hydra:
  sweep:
    dir: multirun/tune_travel
  sweeper:
    direction: maximize
    study_name: tune_travel
    n_trials: 32
    n_jobs: 8
    sampler:
      seed: 0
      n_startup_trials: 8
    params:
      reward.alpha: tag(log, interval(0.02, 2.0))
      reward.radius: interval(60.0, 720.0)
