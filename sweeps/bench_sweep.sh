#!/usr/bin/env bash
# Benchmark: a 3 x 3 x 3 (k x J x noise) sweep of NATS, 16 x 16, 200 trials
# per cell, T = 128.
#   1. the default batched local launcher (one process, cells sharing a program batched)
#   2. one process per cell (27 separate `nats-sim` runs)
# Prints total wall time of each and the batched run's compile/run split.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python)}
out=${OUT:-multirun/bench_sweep}
rm -rf "$out"
common=(trials=200 T=128 progress=false)
start=$(date +%s%N)
"$PY" -m nats_jax -m k=1,3,5 J=2,4,8 noise.sigma2=0.005,0.01,0.02 "${common[@]}" \
  hydra.sweep.dir="$out/batched" | tee "$out.batched.log" | grep -E "programs|cells of" || true
t1=$(( ($(date +%s%N) - start) / 1000000 ))
start=$(date +%s%N)
for k in 1 3 5; do for J in 2 4 8; do for s in 0.005 0.01 0.02; do
  "$PY" -m nats_jax k=$k J=$J noise.sigma2=$s "${common[@]}" \
    hydra.run.dir="$out/separate/k${k}_J${J}_s${s}" > /dev/null
done; done; done
t2=$(( ($(date +%s%N) - start) / 1000000 ))
echo "batched local launcher: $((t1 / 1000)).$(( (t1 % 1000) / 100 )) s wall"
echo "one process per cell:   $((t2 / 1000)).$(( (t2 % 1000) / 100 )) s wall"
echo "speed-up: $(( t2 / t1 )).$(( (t2 * 10 / t1) % 10 ))x"
