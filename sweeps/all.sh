#!/usr/bin/env bash
# All four paper figures with their wall times, two at a time: paper_k1 beside
# paper_agents (no program in common), then paper_k5 beside paper_sparsity, which find
# the programs they run in the persistent compilation cache (paper_k5's are paper_k1's,
# paper_sparsity's paper_agents'). Each experiment's output goes to multirun/<name>.log
# and is printed when it ends; its results are those of running it alone.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p multirun
one() {
  local e=$1 start rc=0
  start=$(date +%s)
  shift
  bash "sweeps/$e.sh" progress=false "$@" > "multirun/$e.log" 2>&1 || rc=$?
  cat "multirun/$e.log"
  echo "$e: $(( $(date +%s) - start )) s wall$([ $rc = 0 ] || echo ", failed (exit $rc)")"
  return $rc
}
for pair in "paper_k1 paper_agents" "paper_k5 paper_sparsity"; do
  read -r a b <<< "$pair"
  one "$a" "$@" & pa=$!
  one "$b" "$@" & pb=$!
  rc=0
  wait $pa || rc=$?
  wait $pb || rc=$?
  [ $rc = 0 ] || exit $rc
done
