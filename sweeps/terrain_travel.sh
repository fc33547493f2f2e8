#!/usr/bin/env bash
# The paper's field study in simulation (conf/experiment/terrain_travel.yaml): metres
# per agent until the one target is located, NATS / nats_flat / point, 200 trials, in
# multirun/terrain_travel/ (travel.csv, figure.{png,pdf}). Extra arguments are Hydra
# overrides (e.g. trials=400).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python)}
"$PY" -m nats_jax experiment=terrain_travel "$@"
