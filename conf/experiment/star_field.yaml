# @package _global_
# STAR's comparison (Bakshi et al., CoRL 2023) in the field (model §13): GUTS (NATS,
# w_v = 0) against STAR (w_v = 1) with stealthy targets (the 40% most concealed cells,
# weighted by 1 / visibility): full recovery within the mission budget and the exposure
# of the positions taken (summary.json "exposure"). The guts_field setting otherwise
# (reward.normalize=ptp; STAR's threat levels with reward.threat_prior 0.05).
defaults:
  - guts_field
  - _self_

world:
  targets: stealthy
aggregate:
  title: "STAR field: stealthy targets, 16 x 20 cells of 60 m, mission budget 60"

hydra:
  sweep:
    dir: multirun/star_field
  sweeper:
    params:
      policy: nats,star
      k: 1,5
      team: guts4
      sim.p_drop: 0.0
