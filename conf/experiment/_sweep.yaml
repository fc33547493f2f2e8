# @package _global_
# Shared by the paper experiments: a multirun, one job per cell, in a stable folder
# (each experiment sets hydra.sweep.dir: multirun/<name>; jobs go to <overrides>/) so that a re-run finds what is done, and aggregation
# of all jobs into one table and figure at the end.
hydra:
  mode: MULTIRUN
  sweep:
    subdir: ${hydra:job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [experiment, hydra.launcher, hydra/launcher, progress, resume]
  callbacks:
    aggregate:
      _target_: nats_jax.sweep.Aggregate
