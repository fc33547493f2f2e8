"""Batching of sweep cells that share a compiled program (used by the local launcher).

`plan` groups a multirun's pending cells by program shape; `run_group` runs one group
as one program (vmap over cells; in async mode the agent axis is padded to the group's
largest J; a group of several policies calls it once per policy) and keeps each cell's
result under its config identity. The job for that cell then `take`s it instead of
simulating, and writes its files as a plain run would. The launcher runs the jobs of a
group right after the group, so at most one group's results are held at a time.
Results are identical to unbatched runs.
"""

from __future__ import annotations

import dataclasses
import json
import time
from typing import NamedTuple

from nats_jax.store import result_identity
from nats_jax.types import Spec

_DONE: dict[str, object] = {}
_RUNS: dict[tuple, object] = {}  # build's memo


class Group(NamedTuple):
    """Cells run by one program: spec (J = the group's largest), shared settings, and
    the indices of its cells in the list given to `plan`."""

    spec: Spec
    trials: int
    precision: str
    memory_mb: float
    members: list[int]


def identity(config: dict) -> str:
    return json.dumps(result_identity(config), sort_keys=True, default=str)


def build(config: dict):
    """config.build(config) (a `config.Run`, or its ConfigError), once per config and
    precision in this process: a sweep asks for every cell's Run when it checks, groups,
    runs and writes the cell (about 10 ms each)."""
    import jax

    from nats_jax import config as config_mod

    key = (json.dumps(config, sort_keys=True, default=str), bool(jax.config.jax_enable_x64))
    if key not in _RUNS:
        _RUNS[key] = config_mod.build(config)
    return _RUNS[key]


def forget_runs():
    """Drops build's memo (the launcher, at the end of a sweep)."""
    _RUNS.clear()


def take(config: dict):
    """The precomputed CellResult of this config, removed from the store, or None."""
    return _DONE.pop(identity(config), None)


def plan(configs: list[dict]) -> list[Group]:
    """The cells of `configs` (each valid, see config.build) grouped by the program that
    runs them: cells that differ only in J (async: padded), the noise model, the
    estimate (those two traced where they differ, see `_same`) or a policy that can
    share a program (`policies.joinable`; the group's Spec.policy the tuple of their
    names, each cell's index set by `params`) share one."""
    from nats_jax.policies import joinable

    groups: dict = {}
    for i, cfg in enumerate(configs):
        run = build(cfg)
        spec = run.spec
        pad = spec.mode == "async"
        noise = spec.one_sided if _static_noise_model(spec) else None
        key = (
            dataclasses.replace(
                spec,
                J=0 if pad else spec.J,
                one_sided=noise,
                estimate=None,
                policy="" if joinable(spec) else spec.policy,
            ),  # fmt: skip
            run.trials,
            run.precision,
            run.memory_mb,
            float(run.params.latency),
        )
        groups.setdefault(key, []).append((i, spec))
    return [
        Group(
            dataclasses.replace(
                members[0][1],
                J=max(s.J for _, s in members),
                one_sided=_same(s.one_sided for _, s in members),
                estimate=_same(s.estimate for _, s in members),
                policy=_policies(s.policy for _, s in members),
            ),
            trials,
            precision,
            memory_mb,
            [i for i, _ in members],
        )
        for (_, trials, precision, memory_mb, _), members in groups.items()
    ]


def _static_noise_model(spec: Spec) -> bool:
    """The cell's policy declares `static_noise_model` (`Policy.static_noise_model`): its
    cells keep one program per noise model, where with the model traced its arrays were
    not bit for bit the static program's (a select of both models' readings changes how
    XLA fuses and rounds the policy's transcendental terms: nats_exact's error table,
    rsi under Gaussian noise in experiment=noise_robustness). Read from the policy built
    on the cell's spec (`policies.declared`, once per spec): plan runs before any program
    is built, and building a policy is cheap, so the declaration stays on the Policy
    rather than in a second place (a config key, a module constant) read here."""
    from nats_jax.policies import declared

    return bool(declared(spec).static_noise_model)


def _policies(names):
    """The members' policy, or the sorted tuple of their policies where they differ: one
    program for all (`policies.switch`), each cell's Params.policy its index (`params`)."""
    names = sorted(set(names))
    return names[0] if len(names) == 1 else tuple(names)


def params(group: Group, run):
    """`run.params` for `group`'s program: Params.policy the index of the cell's policy
    where the group runs several (Spec.policy a tuple)."""
    import jax.numpy as jnp

    if not isinstance(group.spec.policy, tuple):
        return run.params
    return run.params._replace(policy=jnp.int32(group.spec.policy.index(run.spec.policy)))


def _same(values):
    """The members' common value, or None where they differ: the noise model and the
    estimate are then traced, each cell's `Params.one_sided` / `Params.llr` (one program
    for both, the arrays of the two; a group where all agree runs the static program)."""
    values = set(values)
    return values.pop() if len(values) == 1 else None


def compile_group(group: Group, configs: list[dict]) -> float:
    """Compiles the program(s) run_group(group, configs) will run (from a thread, beside
    other groups' compiles and runs; the caller sets the group's precision first);
    returns the seconds it took."""
    from nats_jax.runner import compile_cells

    runs = [build(cfg) for cfg in configs]
    return compile_cells(
        group.spec, [params(group, r) for r in runs], group.trials, group.memory_mb,
        [r.seed for r in runs],
    )  # fmt: skip


def run_group(
    group: Group, configs: list[dict], desc: str, log=print, compiled_s: float = 0.0
) -> dict:
    """Runs the cells `configs` (all or some of `group`'s) as one program and keeps their
    results for `take`; returns {"compile_s", "run_s"}. compiled_s: the seconds
    compile_group spent on this group beforehand (counted as its compile time)."""
    import jax

    from nats_jax.runner import progress_bar, run_cells

    jax.config.update("jax_enable_x64", group.precision == "float64")
    runs = [build(cfg) for cfg in configs]  # dtypes follow x64
    cells = [params(group, r) for r in runs]
    bar = progress_bar(all(cfg.get("progress", True) for cfg in configs), desc, "chunk")
    t0 = time.perf_counter()
    results = run_cells(
        group.spec,
        cells,
        [r.seed for r in runs],
        group.trials,
        progress=bar,
        memory_mb=group.memory_mb,
    )
    if bar is not None:
        bar.close()
    for cfg, res in zip(configs, results):
        _DONE[identity(cfg)] = res._replace(compile_s=res.compile_s + compiled_s / len(results))
    stats = {
        "compile_s": compiled_s + sum(r.compile_s for r in results),
        "run_s": sum(r.run_s for r in results),
    }
    log(
        f"{desc}: compile {stats['compile_s']:.1f} s, run {stats['run_s']:.1f} s "
        f"(wall {time.perf_counter() - t0:.1f} s)"
    )
    return stats


def forget():
    """Drops results no job took (a job that failed before writing)."""
    _DONE.clear()
