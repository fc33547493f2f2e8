# @package _global_
# Paper, section "Synthetic data", figure "16x16, k=1, J=4": full recovery against T (and T/J)
# for all eight policies, 40 trials.
defaults:
  - _sweep
  - _self_

k: 1
J: 4
T: 128
trials: 40
aggregate:
  kind: curves
  title: "16x16, k=1, J=4"

hydra:
  sweep:
    dir: multirun/paper_k1
  sweeper:
    params:
      policy: nats,rnd,point,ig,bints,rsi,nats_flat,nats_exact
