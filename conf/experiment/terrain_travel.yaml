# @package _global_
# The paper's field study in simulation: a 240 m x 240 m hilly area (8 x 8 cells of
# 30 m, generated terrain with 21 m relief, line of sight cut by hills), one target, two
# agents paying for travel (alpha = 1, durations from distance at 1 m per time unit),
# depth-aware detector noise fitted from samples. Metres per agent until the target is
# located, for NATS with the fitted noise, NATS ignoring it (nats_flat) and exhaustive
# search (point). The paper reports 416 m (SE 49), 563 m (SE 98) and 1062 m.
defaults:
  - _sweep
  - override /noise: fitted
  - _self_

k: 1
J: 2
T: 192
trials: 200
grid:
  n1: 8
  n2: 8
  cell_size: 30.0
noise:
  samples: data/detector_samples_field.csv
terrain:
  kind: generated
  seed: 0
reward:
  # the travel weight of the policies with a travel term; point has none (a setting
  # nothing in a cell reads is refused): its stays 0
  alpha: ${oc.select:extra.alpha.${policy.name},0.0}
extra:
  alpha: {nats: 1.0, nats_flat: 1.0, nats_exact: 1.0}
sim:
  speed: 1.0
  sense_time: 10.0
  jitter: 0.1
aggregate:
  kind: travel
  title: "240 m x 240 m terrain, k=1, J=2, alpha=1: travel until located"

hydra:
  sweep:
    dir: multirun/terrain_travel
  sweeper:
    params:
      policy: nats,nats_flat,point,nats_exact
