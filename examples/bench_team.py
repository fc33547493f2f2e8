"""Decisions per second of the mixed-team field cell against the same cell with one
sensor kind (model §13), measured alternately, back to back.

    JAX_PLATFORMS=cpu python examples/bench_team.py [--trials 50] [--rounds 3]

The cell is experiment=guts_field's (16 x 20 cells of 60 m, generated terrain, NATS,
k = 5, T = 256, mission budget 60, communication on) with team=guts4 (three ground
robots and one aerial) and team=ground4 (four ground robots). Each team's program is
compiled once; then the rounds alternate the two runs, so shared load hits both alike.
"""

from __future__ import annotations

import argparse

from hydra import compose, initialize_config_module

from nats_jax import config
from nats_jax.runner import run_cell


def cell(team: str, trials: int):
    with initialize_config_module("nats_jax.conf", version_base=None):
        cfg = compose(
            "config",
            overrides=["experiment=guts_field", f"team={team}", "policy=nats", "k=5",
                       f"trials={trials}", "progress=false"],
        )  # fmt: skip
    return config.build(cfg)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    runs = {team: cell(team, args.trials) for team in ("guts4", "ground4")}
    for r in runs.values():  # compile (and warm) each program once
        run_cell(r.spec, r.params, r.seed, r.trials)
    rates = {team: [] for team in runs}
    for i in range(args.rounds):
        for team, r in runs.items():
            res = run_cell(r.spec, r.params, r.seed, r.trials)
            rates[team].append(res.decisions / res.run_s)
            print(f"round {i}: {team}: {rates[team][-1]:,.0f} decisions/s ({res.run_s:.2f} s)")
    best = {team: max(v) for team, v in rates.items()}
    print(
        f"best of {args.rounds}: guts4 (mixed) {best['guts4']:,.0f}, ground4 (one kind) "
        f"{best['ground4']:,.0f} decisions/s; ratio {best['guts4'] / best['ground4']:.2f}"
    )


if __name__ == "__main__":
    main()
