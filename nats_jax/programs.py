"""Compiled programs: one per spec, batch shape and traced-parameter shapes, cached.

A program runs `cells` cells x `trials` trials of one spec: the trial functions of
`simulate.make` vmapped over trials (params shared) and over cells (params batched,
except SHARED), jitted and compiled ahead of time. The host runner (`nats_jax.runner`)
calls its `init` once per chunk of trials and its `run` once per chunk of events.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax.policies import declared
from nats_jax.sensing import Hints
from nats_jax.simulate import Env, make, n_steps, trial_keys
from nats_jax.types import Params, Spec


class Program(NamedTuple):
    """Compiled programs for `cells` cells x `trials` trials of one spec."""

    env: Env
    init: Callable  # (keys (cells, trials, 2), params (cells, ...)) -> State batch
    run: Callable  # (State batch, params) -> (State batch, Record chunk (cells, trials, chunk..))
    finish: Callable  # (Record (cells, trials, n_steps, ...)) -> Record (cells, trials, T, ...)
    chunk: int  # scan steps per `run` call
    compile_s: float  # wall time spent tracing and compiling init and run
    trial_sharding: object  # where keys go: the trial axis split over the local devices
    shared_sharding: object  # where params go: replicated


_PROGRAMS: dict = {}  # _cache_key -> Program

# Traced numbers are batched over cells, except the travel settings alpha and radius and
# STAR's risk weight: NATS branches on them (no travel or risk term: a shortcut), and a
# branch on a batched value would run both sides. Cells batched together share them
# (run_cells groups by them). Cells that all have a travel term (alpha > 0 or a finite
# radius: NATS's travel branch in every decision) batch them too (`travel=True`): the
# branch is then a select of two computed sides whose travel side every cell takes, so it
# costs nothing (runner._plans); a batched risk weight is a select of both sides too.
# Params.policy, the branch of a program for several policies (Spec.policy a tuple,
# batch.plan), is never batched: one branch runs, and its cells run apart (run_cells).
SHARED = ("alpha", "radius", "risk")
UNBATCHED = ("policy",)
CELL_AXES = Params(**{f: None if f in SHARED + UNBATCHED else 0 for f in Params._fields})
CELL_AXES_TRAVEL = Params(**{f: None if f in UNBATCHED else 0 for f in Params._fields})


def has_travel(p: Params) -> bool:
    """The cell's decisions take NATS's travel branch (reward.choose_travel)."""
    return float(p.alpha) != 0 or bool(np.isfinite(float(p.radius)))


def stack_params(params: list[Params], travel: bool = False) -> Params:
    """Cell-batched params (leading axis = cells; SHARED fields from the first cell, all
    cells must agree on them, unless `travel`: batched too; UNBATCHED fields always from
    the first cell, all cells agreeing); failure lists padded to one length."""
    for f in UNBATCHED if travel else SHARED + UNBATCHED:
        vals = {float(getattr(p, f)) for p in params}
        if len(vals) > 1:
            raise ValueError(f"cells batched into one program must share {f}; got {vals}")
    n = max(p.fail_times.shape[0] for p in params)
    params = [
        p._replace(
            fail_times=jnp.pad(
                p.fail_times, (0, n - p.fail_times.shape[0]), constant_values=jnp.inf
            )
        )
        for p in params
    ]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *params)
    fields = (() if travel else SHARED) + UNBATCHED
    return stacked._replace(**{f: getattr(params[0], f) for f in fields})


def param_shapes(params: Params) -> tuple:
    """Shapes and dtypes of the traced parameters (what a program depends on besides
    the spec; their values may change)."""
    return tuple((x.shape, str(x.dtype)) for x in jax.tree.leaves(params))


def _cache_key(spec: Spec, cells: int, trials: int, params: Params, visible: str):
    """A program is reused for the same spec, batch shape, visibility source, precision,
    devices and the shapes and dtypes of the traced parameters (values may change; a
    new shape, e.g. a longer sim.fail_times, compiles a new program; batched travel
    settings, `stack_params(travel=True)`, are such a shape)."""
    return (
        spec,
        cells,
        trials,
        visible,
        param_shapes(params),
        bool(jax.config.jax_enable_x64),
        jax.local_device_count(),
    )


def is_cached(spec: Spec, cells: int, trials: int, params: Params, visible: str) -> bool:
    return _cache_key(spec, cells, trials, params, visible) in _PROGRAMS


def chunk_length(n: int, pieces: int = 8) -> int:
    """Scan steps per host call: the largest divisor of n that is at most n / pieces
    (so progress is reported about `pieces` times), or n when no divisor is that fine."""
    best = max(d for d in range(1, max(1, n // pieces) + 1) if n % d == 0)
    return best if best * 4 * pieces >= n else n


def hints(spec: Spec) -> Hints:
    """The hints of the spec's sensor (`nats_jax.sensing.Hints`: plain values), read off
    the spec's declared policy (`policies.declared`, built once per spec) rather than a
    loop of their own."""
    return declared(spec).sensor.hints


def chunk_steps(spec: Spec) -> int:
    """Scan steps per host call (`chunk_length`); a sensor whose steps read a growing
    number of history rows (`Hints.row_buckets`) runs a trial in one chunk: its steps
    differ by the rows they read (Env.run), so a chunk is not one program for every
    start."""
    n = n_steps(spec)
    return n if hints(spec).row_buckets else chunk_length(n)


def devices_for(trials: int) -> int:
    """Local devices the trial axis is split over: all of them when they divide
    `trials` (run_cells rounds its chunks up to a multiple), else one."""
    n = jax.local_device_count()
    return n if trials % n == 0 else 1


def use_compile_cache():
    """Turns on JAX's persistent compilation cache for this process (once), unless the
    caller set one: $NATS_JAX_COMPILE_CACHE, else $NATS_JAX_CACHE/xla, else
    ~/.cache/nats_jax/xla; NATS_JAX_COMPILE_CACHE=off leaves it off. A rerun, or a later
    sweep that needs a program an earlier one compiled, then loads it from disk. Its
    entries are written atomically (`nats_jax.xla_cache`)."""
    from nats_jax import xla_cache

    where = os.environ.get("NATS_JAX_COMPILE_CACHE")
    if where == "off" or jax.config.jax_compilation_cache_dir:
        return
    if not where:
        root = os.environ.get("NATS_JAX_CACHE") or os.path.join(
            os.path.expanduser("~"), ".cache", "nats_jax"
        )
        where = os.path.join(root, "xla")
    xla_cache.install(where)  # entries complete or absent, never truncated
    jax.config.update("jax_compilation_cache_dir", where)


@functools.cache  # once per process
def unrolled_threefry():
    """Lowers JAX's threefry2x32 hash on CPU unrolled, in an outlined function, as JAX
    does on every other platform, instead of its CPU default (a 5-step rolled loop).
    Integer operations only (uint32 adds, xors, rotations): every random draw keeps its
    bits. What changes is the compile: a rolled loop is a while loop of its own per
    random call (a simulation step has about a dozen: keys folded and split, the
    readings, the jitter, the policy's draws), each with its body's kernels, copies and
    loop state; unrolled, a call is one elementwise kernel (the paper cell's nats step:
    255 -> 185 kernels, 12 -> 2 loops; noise_robustness's compile about 40 % shorter,
    docs/study.md). Process-wide
    (a lowering rule); called once, before the first program is traced. Where JAX's
    internals moved (another version), the default lowering stays."""
    try:
        from jax._src.random import threefry2x32 as tf
        from jax.interpreters import mlir

        rule, prim = tf._threefry2x32_lowering_rule, tf.threefry2x32_p
    except (ImportError, AttributeError):  # pragma: no cover (another JAX)
        return
    mlir.register_lowering(prim, rule, platform="cpu", inline=False)


class Jitted(NamedTuple):
    """A cell's jitted, not yet compiled, programs and the arguments they compile for."""

    env: object  # nats_jax.make's Env
    chunk: int  # events per run call
    init: object  # jax.jit(batched(env.init))
    run: object  # jax.jit(batched(run_chunk))
    finish: object  # jax.jit(batched(env.finish)), compiled at its first call
    keys: jax.Array  # (cells, trials, 2) on by_trial
    params: Params  # on shared
    by_trial: jax.sharding.NamedSharding
    shared: jax.sharding.NamedSharding


def jitted(spec: Spec, cells: int, trials: int, params: Params, visible: str = "pooled") -> Jitted:
    """The jitted init and run of `program` (what it compiles; `bench --compile` times the
    trace, lowering and compilation of each apart)."""
    axes = CELL_AXES_TRAVEL if params.alpha.ndim else CELL_AXES  # stack_params(travel=)
    use_compile_cache()
    unrolled_threefry()
    env = make(spec, visible=visible)
    chunk = chunk_steps(spec)

    def batched(f):  # over trials (params shared), then over cells
        return jax.vmap(jax.vmap(f, in_axes=(0, None)), in_axes=(0, axes))

    mesh = jax.sharding.Mesh(np.array(jax.local_devices()[: devices_for(trials)]), ("trials",))
    by_trial = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(None, "trials"))
    shared = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    keys = jax.device_put(jnp.stack([trial_keys(0, trials)] * cells), by_trial)
    params = jax.device_put(params, shared)
    init_fn = jax.jit(batched(env.init), in_shardings=(by_trial, shared), out_shardings=by_trial)

    def run_chunk(s, p):  # named: jax.log_compiles reports its traces by this name
        return env.run(s, p, chunk)

    run_fn = jax.jit(batched(run_chunk), in_shardings=(by_trial, shared), out_shardings=by_trial)
    finish = jax.jit(batched(env.finish))
    return Jitted(env, chunk, init_fn, run_fn, finish, keys, params, by_trial, shared)


def program(
    spec: Spec, cells: int, trials: int, params: Params, visible: str = "pooled"
) -> Program:
    """Compiled (init, run) for one spec and batch shape; params batched over cells.

    Cached (`_cache_key`): a change of any traced number (k, sigma2, alpha, n_agents,
    latency, ...) reuses the same program. With several local devices (GPUs, or CPU
    host devices from XLA_FLAGS=--xla_force_host_platform_device_count=N) the trial
    axis is sharded over them; trials are independent, so nothing is communicated.
    """
    key = _cache_key(spec, cells, trials, params, visible)
    if key in _PROGRAMS:
        return _PROGRAMS[key]
    t0 = time.perf_counter()
    j = jitted(spec, cells, trials, params, visible)
    init = j.init.lower(j.keys, j.params).compile()
    state = jax.eval_shape(j.init, j.keys, j.params)
    run = j.run.lower(state, j.params).compile()
    prog = Program(
        j.env, init, run, j.finish, j.chunk, time.perf_counter() - t0, j.by_trial, j.shared
    )
    _PROGRAMS[key] = prog
    return prog
