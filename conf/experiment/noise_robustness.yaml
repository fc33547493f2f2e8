# @package _global_
# Where each policy breaks as the noise grows, and whether knowing the noise
# helps. sigma2 (band-0 variance; bands (1, 4, 9)) x noise model x all eight policies on
# the paper cell (16 x 16, k = 5, J = 4), each scored by model §8's estimate (the
# paper's metric) and by the likelihood-ratio estimate (estimate=llr, nats_jax/llr.py).
# sigma2 is traced: one program per policy, noise model and estimate (32), each running
# its 7 sigma2 cells at once.
defaults:
  - _sweep
  - _self_

k: 5
J: 4
T: 256
trials: 200
report_T: [64, 128, 192, 256]
aggregate:
  kind: noise
  threshold: 0.5
  title: "16x16, k=5, J=4, T=256"

hydra:
  sweep:
    dir: multirun/noise_robustness
  sweeper:
    params:
      policy: nats,rnd,point,ig,bints,rsi,nats_flat,nats_exact
      noise.model: one_sided,gaussian
      noise.sigma2: 0.005,0.01,0.02,0.03,0.05,0.1,0.2
      estimate: policy,llr
