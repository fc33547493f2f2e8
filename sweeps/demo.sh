#!/usr/bin/env bash
# Small sweep (seconds) that regenerates the table the notebook ships:
# notebooks/data/demo/{table,thresholds,paired,paired_time}.csv. Extra arguments are Hydra overrides.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python)}
out=notebooks/data/demo
rm -rf "$out"
"$PY" -m nats_jax -m policy=nats,rnd,ig k=2 J=2 T=64 trials=24 grid.n1=8 grid.n2=8 \
  progress=false aggregate.kind=curves "aggregate.title='8x8 grid, k = 2, J = 2 (demo)'" \
  'aggregate.paired=[nats,rnd]' \
  hydra.sweep.dir="$out" hydra.sweep.subdir='${hydra:job.override_dirname}' \
  hydra.job.config.override_dirname.exclude_keys='[progress,aggregate.kind,aggregate.title,aggregate.paired]' \
  '+hydra.callbacks.aggregate._target_=nats_jax.sweep.Aggregate' "$@"
# Keep only the aggregated tables and figure; per-job arrays are not shipped.
find "$out" -mindepth 1 -maxdepth 1 -type d -exec rm -rf {} +
rm -f "$out/multirun.yaml"
