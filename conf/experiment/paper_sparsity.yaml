# @package _global_
# Paper, section "Synthetic data", figure "J=4, recovery >= 0.5": time T/J to reach mean
# full recovery 0.5 against sparsity k, per policy, 40 trials.
defaults:
  - _sweep
  - _self_

J: 4
T: 320
trials: 40
sim:
  # One program for both T = 320 experiments (paper_agents' J up to 16, paper_sparsity's
  # J = 4 in 16 agent slots): compiled once, then loaded from the persistent compilation
  # cache; padding gives the same arrays as J slots.
  J_max: 16
aggregate:
  kind: sparsity
  threshold: 0.5
  title: "16x16, J=4: time to full recovery > 0.5"

hydra:
  sweep:
    dir: multirun/paper_sparsity
  sweeper:
    params:
      policy: nats,rnd,point,ig,bints,rsi,nats_flat,nats_exact
      k: 1,2,3,4,5,6,8,10
