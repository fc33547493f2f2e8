# @package _global_
# The SPATS setting (Ghods et al., UAI 2021) with region sensing (model §11): 16 x 16,
# k in {1, 5}, J in {1, 2, 4, 8}, T = 128, mu_s = 16, sigma2 = 1 (one reading of an
# s x s square: x . beta + N(0, 1), x = 1/s on its cells); full recovery against T
# and T/J for nats and rnd. One program per policy (sim.J_max pads J; k is traced).
defaults:
  - _sweep
  - override /sensing: region
  - _self_

T: 128
trials: 50  # the SPATS code's count
mu_s: 16.0
noise:
  sigma2: 1.0
sim:
  J_max: 8
aggregate:
  kind: curves
  title: "region sensing, 16x16, sigma2=1, mu_s=16"

hydra:
  sweep:
    dir: multirun/spats_region
  sweeper:
    params:
      policy: nats,rnd
      k: 1,5
      J: 1,2,4,8
