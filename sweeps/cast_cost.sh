#!/usr/bin/env bash
# CAST against NATS's travel weight on the pyramid cell (experiment=cast_cost) and on
# CAST's own setting, region sensing with travel timing (experiment=cast_region); one
# folder per cell set, the same seeds in every cell (paired). docs/results/cast.md.
#   bash sweeps/cast_cost.sh [pyramid|region] [extra overrides...]
set -euo pipefail
cd "$(dirname "$0")/.."
which=${1:-pyramid}
shift || true
case $which in
  pyramid) e=cast_cost ;;
  region) e=cast_region ;;
  *) echo "usage: bash sweeps/cast_cost.sh [pyramid|region] [overrides...]" >&2; exit 2 ;;
esac
sim() { python -m nats_jax "$@"; }
sim -m experiment=$e "$@"                                                   # NATS, alpha sweep
sim -m experiment=$e policy=rnd reward.alpha=0 "$@"
sim -m experiment=$e policy=cast reward.alpha=0 reward.cost=0.1,0.3,1 "$@"  # CAST, lambda sweep
# Ablations at lambda 0.3: each change alone, and CAST before both.
sim -m experiment=$e policy=cast reward.alpha=0 reward.cost=0.3 cast.branching=prior "$@"
sim -m experiment=$e policy=cast reward.alpha=0 reward.cost=0.3 cast.prior_cost=false "$@"
sim -m experiment=$e policy=cast reward.alpha=0 reward.cost=0.3 cast.branching=prior \
  cast.prior_cost=false "$@"
