# @package _global_
# Pyramid (model §2) against region sensing (model §11) on one common cell: 16 x 16,
# k = 5, J = 4, T = 128, mu_s = 16, Gaussian noise with sigma2 = 1 per reading (the
# pyramid's deeper bands keep their larger variances), sbl.gamma0 = 1e4 for both (the
# region default), nats and rnd. A pyramid action reads 12 cells, a region action one
# number: README, "Pyramid against region sensing", compares per action and per reading.
defaults:
  - _sweep
  - _self_

T: 128
J: 4
k: 5
trials: 50
mu_s: 16.0
noise:
  model: gaussian
  sigma2: 1.0
sbl:
  gamma0: 1.0e4
aggregate:
  kind: curves
  title: "pyramid vs region sensing, 16x16, k=5, J=4, sigma2=1, mu_s=16"

hydra:
  sweep:
    dir: multirun/sensing_compare
  sweeper:
    params:
      sensing: pyramid,region
      policy: nats,rnd
