#!/usr/bin/env bash
# Region sensing in the SPATS setting (conf/experiment/spats_region.yaml): nats and rnd,
# k in {1, 5}, J in {1, 2, 4, 8}; table and figure in multirun/spats_region/.
set -euo pipefail
cd "$(dirname "$0")/.."
exec nats-sim experiment=spats_region "$@"
