# @package _global_
# GUTS's comparison (Bakshi et al., ICRA 2023) in the field (model §13): mixed teams of
# ground robots (radius-3 views, variance by terrain visibility) and aerial robots
# (twice as fast, reading their flight line) over generated terrain of 60 m cells, one
# cell per time unit, a mission budget; NATS (= GUTS: w_v = 0), RSI, coverage (point)
# and random; k in {1, 5}; 4 and 8 agents (team=guts4, guts8); communication on
# (p_drop = 0) and off (p_drop = 1: no robot receives another's readings). Full
# recovery within the budget is full_recovery_at[T] (metrics repeat after the end).
# Sized for a 2-core machine: a 16 x 20 map (their maps are about 31 x 39; pass
# grid.n1=31 grid.n2=39 for that), docs/results/teams.md. The score normalises each
# term by its range over the candidates (reward.normalize=ptp), as their code does.
defaults:
  - _sweep
  - override /team: guts4
  - _self_

k: 5
T: 256
trials: 100
report_T: [64, 128, 256]
grid:
  n1: 16
  n2: 20
  cell_size: 60.0
terrain:
  kind: generated
  seed: 0
  fine_size: 60.0
  relief_m: 60.0
reward:
  # NATS's score (nats; star in star_field): travel weight 0.1, each term over its range
  # (ptp), as the GUTS/STAR code. rsi, point and rnd have no score: a setting nothing in
  # a cell reads is refused, so theirs stay at the defaults (0, mean).
  alpha: ${oc.select:extra.score.${policy.name}.alpha,0.0}
  normalize: ${oc.select:extra.score.${policy.name}.normalize,mean}
extra:
  score:  # the score's settings of the policies that have one
    nats: {alpha: 0.1, normalize: ptp}
    star: {alpha: 0.1, normalize: ptp}
sim:
  speed: 60.0
  sense_time: 1.0
  jitter: 0.1
  budget: 60.0
aggregate:
  kind: curves
  title: "GUTS field: 16 x 20 cells of 60 m, mission budget 60"

hydra:
  sweep:
    dir: multirun/guts_field
  sweeper:
    params:
      policy: nats,rsi,point,rnd
      k: 1,5
      team: guts4,guts8
      sim.p_drop: 0.0,1.0
