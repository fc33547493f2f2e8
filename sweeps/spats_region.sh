#!/usr/bin/env bash
# Region sensing in the SPATS setting (conf/experiment/spats_region.yaml): nats and rnd,
# k in {1, 5}, J in {1, 2, 4, 8}; table.csv and figure_by_k.png in multirun/spats_region/.
# Extra arguments are Hydra overrides (e.g. trials=100).
set -euo pipefail
cd "$(dirname "$0")/.."
nats-sim experiment=spats_region "$@"
"$(dirname "$(command -v nats-sim)")/python" sweeps/spats_region_plot.py multirun/spats_region
