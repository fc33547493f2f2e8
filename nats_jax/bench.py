"""Benchmark: agent decisions per second after warm-up, compile time apart.

    python -m nats_jax.bench [--trials 1024] [--repeats 3] [--policies nats,...] [key=value ...]

Overrides use the app's config keys (e.g. `k=1 J=8 grid.n1=32`). Every run records
recovery after every measurement, as the app does. Peak memory is the process's
maximum resident set size.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys


def bench_cell(overrides: list[str], trials: int, repeats: int) -> dict:
    import jax
    from hydra import compose, initialize_config_module

    from nats_jax import config as config_mod
    from nats_jax.policies import available
    from nats_jax.simulate import run_cell

    with initialize_config_module("nats_jax.conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides + [f"trials={trials}"])
    jax.config.update("jax_enable_x64", cfg.precision == "float64")
    spec, params = config_mod.build(cfg, policies=available())
    first = run_cell(spec, params, int(cfg.seed), trials)  # compiles, then runs once
    runs = [run_cell(spec, params, int(cfg.seed) + 1 + r, trials).run_s for r in range(repeats)]
    run_s = statistics.median(runs)
    return {
        "policy": spec.policy, "grid": f"{spec.n1}x{spec.n2}", "k": int(cfg.k), "J": spec.J,
        "T": spec.T, "mode": spec.mode, "trials": trials, "decisions": first.decisions,
        "compile_s": round(first.compile_s, 3), "run_s_median": round(run_s, 4),
        "decisions_per_s": round(first.decisions / run_s),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "device": str(jax.devices()[0]), "precision": cfg.precision,
    }


def main(argv: list[str] | None = None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--policies", default=None, help="comma-separated; default: the config's")
    ap.add_argument("--json", action="store_true", help="print one JSON line per cell")
    ap.add_argument("overrides", nargs="*", help="config overrides key=value")
    args = ap.parse_args(argv)
    import logging

    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)
    policies = args.policies.split(",") if args.policies else [None]
    for pol in policies:
        ov = list(args.overrides) + ([f"policy={pol}"] if pol else [])
        r = bench_cell(ov, args.trials, args.repeats)
        if args.json:
            print(json.dumps(r))
        else:
            print(f"{r['policy']:>9} {r['grid']} k={r['k']} J={r['J']} T={r['T']} {r['mode']} "
                  f"trials={r['trials']}: {r['decisions_per_s']:>9,} decisions/s "
                  f"(median run {r['run_s_median']:.3f} s over {args.repeats}), "
                  f"compile {r['compile_s']:.2f} s, peak RSS {r['peak_rss_mib']} MiB "
                  f"[{r['device']}, {r['precision']}]")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
