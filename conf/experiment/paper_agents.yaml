# @package _global_
# Paper, section "Synthetic data", figure "k=5, recovery >= 0.7": time T/J to reach mean
# full recovery 0.7 against the number of agents J, per policy, 40 trials.
defaults:
  - _sweep
  - _self_

k: 5
T: 320
trials: 40
sim:
  # One program for both T = 320 experiments (paper_agents' J up to 16, paper_sparsity's
  # J = 4 in 16 agent slots): compiled once, then loaded from the persistent compilation
  # cache; padding gives the same arrays as J slots.
  J_max: 16
aggregate:
  kind: agents
  threshold: 0.7
  title: "16x16, k=5: time to full recovery > 0.7"

hydra:
  sweep:
    dir: multirun/paper_agents
  sweeper:
    params:
      policy: nats,rnd,point,ig,bints,rsi,nats_flat,nats_exact
      J: 1,2,4,8,16
