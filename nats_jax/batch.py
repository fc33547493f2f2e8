"""Batching of sweep cells that share a compiled program (used by the local launcher).

Before a multirun's jobs run one by one, `precompute` groups the pending cells by
program shape, runs each group as one program (vmap over cells; in async mode the
agent axis is padded to the group's largest J), and keeps each cell's result under its
config identity. The job for that cell then `take`s it instead of simulating, and
writes its files as a plain run would. Results are identical to unbatched runs.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

from nats_jax.store import result_identity

_DONE: dict[str, object] = {}


def identity(config: dict) -> str:
    return json.dumps(result_identity(config), sort_keys=True, default=str)


def take(config: dict):
    """The precomputed CellResult of this config, removed from the store, or None."""
    return _DONE.pop(identity(config), None)


def plan(configs: list[dict]) -> list[tuple]:
    """[(spec, trials, precision, memory_mb, [config, ...])]: cells grouped by the
    program that runs them.

    Cells whose config does not validate are left out (their job reports the error).
    """
    from nats_jax import config as config_mod
    from nats_jax.policies import available

    groups: dict = {}
    for cfg in configs:
        try:
            spec, _ = config_mod.build(cfg, policies=available())
        except config_mod.ConfigError:
            continue
        pad = spec.mode == "async"
        key = (dataclasses.replace(spec, J=0) if pad else spec, int(cfg["trials"]),
               cfg.get("precision", "float32"), float(cfg["sim"]["memory_mb"]),
               float(cfg["sim"]["latency"]))  # shared by a batch: see simulate.CELL_AXES
        groups.setdefault(key, []).append((cfg, spec))
    out = []
    for (_, trials, precision, memory_mb, _), members in groups.items():
        spec = dataclasses.replace(members[0][1], J=max(m[1].J for m in members))
        out.append((spec, trials, precision, memory_mb, [m[0] for m in members]))
    return out


def precompute(configs: list[dict], log=print) -> dict:
    """Runs every group of `plan(configs)`; returns {"groups", "cells", "compile_s", "run_s"}."""
    import jax
    from tqdm import tqdm

    from nats_jax import config as config_mod
    from nats_jax.simulate import run_cells

    groups = plan(configs)
    stats = {"groups": len(groups), "cells": 0, "compile_s": 0.0, "run_s": 0.0}
    for g, (spec, trials, precision, memory_mb, members) in enumerate(groups):
        jax.config.update("jax_enable_x64", precision == "float64")
        params = [config_mod.build(cfg)[1] for cfg in members]  # dtypes follow x64
        desc = f"batch {g + 1}/{len(groups)}: {len(members)} cells of {spec.policy}"
        show = all(cfg.get("progress", True) for cfg in members)
        bar = tqdm(total=None, desc=desc, unit="chunk", delay=2.0, file=sys.stderr,
                   leave=False, disable=not show)

        def progress(done, total):
            bar.total, bar.n = total, done
            bar.refresh()

        t0 = time.perf_counter()
        results = run_cells(spec, params, [int(cfg["seed"]) for cfg in members], trials,
                            progress=progress, memory_mb=memory_mb)
        bar.close()
        compile_s = sum(r.compile_s for r in results)
        run_s = sum(r.run_s for r in results)
        stats["cells"] += len(members)
        stats["compile_s"] += compile_s
        stats["run_s"] += run_s
        for cfg, res in zip(members, results):
            _DONE[identity(cfg)] = res
        log(f"{desc}: compile {compile_s:.1f} s, run {run_s:.1f} s "
            f"(wall {time.perf_counter() - t0:.1f} s)")
    return stats
