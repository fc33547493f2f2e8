#!/usr/bin/env bash
# All four paper figures, one after the other, with their wall times.
set -euo pipefail
cd "$(dirname "$0")/.."
for e in paper_k1 paper_k5 paper_agents paper_sparsity; do
  start=$(date +%s)
  bash "sweeps/$e.sh" progress=false "$@"
  echo "$e: $(( $(date +%s) - start )) s wall"
done
