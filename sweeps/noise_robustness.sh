#!/usr/bin/env bash
# The noise sweep (conf/experiment/noise_robustness.yaml): 8 policies x 2 noise
# models x 7 sigma2 x 2 estimates, one Hydra job per cell in multirun/noise_robustness/,
# then table.csv, thresholds.csv and figure.{png,pdf} there. Extra arguments are Hydra
# overrides (e.g. trials=400).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python)}
"$PY" -m nats_jax experiment=noise_robustness "$@"
