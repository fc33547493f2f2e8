#!/usr/bin/env bash
# The six-target 510 m field case (conf/experiment/terrain_targets.yaml): targets
# located against the travel budget per agent, NATS / nats_flat / nats_exact at alpha =
# 0.1, 0.3 and 1, and point (no travel term: once, alpha 0), 100 trials, in
# multirun/terrain_targets/ (budget.csv, figure.{png,pdf}).
# Extra arguments are Hydra overrides.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python)}
"$PY" -m nats_jax experiment=terrain_targets "$@"
"$PY" -m nats_jax experiment=terrain_targets policy=point reward.alpha=0 "$@"
