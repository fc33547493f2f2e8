#!/usr/bin/env bash
# Reproduces the paper's figure for experiment paper_k1 (conf/experiment/paper_k1.yaml):
# one Hydra job per cell in multirun/paper_k1/, then table.csv, thresholds.csv and
# figure.{png,pdf} there. Extra arguments are Hydra overrides (e.g. trials=200).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python)}
"$PY" -m nats_jax experiment=paper_k1 "$@"
