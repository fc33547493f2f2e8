#!/usr/bin/env bash
# The learned policy's comparison (docs/results/learned.md): every policy named (default
# nats, bints, nats_exact, rnd and ppo_search) on the three training cells and the three
# held-out ones, 500 trials each, the same seed (paired: trial i of every policy sees the
# same world), one folder per cell under OUT (default multirun/learned):
#   bash examples/ppo_search_eval.sh [OUT] [POLICY,...]
# then per cell: python -m nats_jax.aggregate OUT/CELL --paired ppo_search,nats
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-multirun/learned}
policies=${2:-nats,bints,nats_exact,rnd,ppo_search}
common="noise.model=one_sided trials=500 seed=7 progress=false"
declare -A cells=(
  [train_8x8_k2_J2]="grid.n1=8 grid.n2=8 k=2 J=2 T=40 noise.sigma2=0.005"
  [train_10x10_k3_J3]="grid.n1=10 grid.n2=10 k=3 J=3 T=60 noise.sigma2=0.005"
  [train_12x12_k4_J4]="grid.n1=12 grid.n2=12 k=4 J=4 T=90 noise.sigma2=0.005"
  [held_grid_14x14]="grid.n1=14 grid.n2=14 k=2 J=2 T=120 noise.sigma2=0.005"
  [held_k6]="grid.n1=8 grid.n2=8 k=6 J=2 T=40 noise.sigma2=0.005"
  [held_sigma2_0.02]="grid.n1=8 grid.n2=8 k=2 J=2 T=40 noise.sigma2=0.02"
)
IFS=, read -ra ps <<< "$policies"
for cell in train_8x8_k2_J2 train_10x10_k3_J3 train_12x12_k4_J4 held_grid_14x14 held_k6 \
  held_sigma2_0.02; do
  for p in "${ps[@]}"; do
    # the learned policy runs on grids outside its training range here, on purpose
    PYTHONPATH=examples PPO_SEARCH_ANY_GRID=1 python -m nats_jax -m policy="$p" \
      ${cells[$cell]} $common hydra.sweep.dir="$out/$cell/$p" > /dev/null
    echo "$cell $p done"
  done
done
