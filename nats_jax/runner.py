"""Host runner: every trial of one or more cells, in chunks that fit in memory, with
progress between chunks of events (the compiled programs come from `nats_jax.programs`)."""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import checks, programs
from nats_jax.simulate import Record, make, n_steps, trial_keys, visible_source
from nats_jax.types import Params, Spec


class CellResult(NamedTuple):
    records: Record  # numpy leaves (trials, T, ...); travel (trials, T, n_agents)
    compile_s: float  # tracing + compilation, this cell's share (0 when cached)
    run_s: float  # execution wall time, this cell's share of its batch
    decisions: int  # trials * T


def bytes_per_trial(spec: Spec, params: Params) -> int:
    """Rough device memory one trial needs at once: its state twice (the scan carry is
    updated out of place at chunk boundaries), its records, per-decision temporaries
    over the A candidate actions, the sensor's own (`Hints.temp_floats`) and the
    policy's (`Policy.sizes`: CAST's search tree, for every agent deciding at once).
    It depends on the values only through the program variant, so it is computed once
    per (spec, variant, parameter shapes, precision): validation asks for every cell of
    a sweep."""
    return _sizes(spec, params)[0]


def work_per_decision(spec: Spec, params: Params) -> dict[str, float]:
    """One decision's time relative to the paper cell's NATS decision, as factors (each
    at least 1; their product is the work) by the config key that sets them, for
    `config.validate`'s time estimate: the grid's size (grid.n1: M / 256), the EM
    iterations every belief and estimate runs (sbl.em_iters / 30), for moving targets
    the walk's world.max_steps sub-steps between two events (WALK_STEP_WORK each; the
    cap, where the loop stops once no target has steps left), and the policy's own
    work (`Policy.sizes`: CAST's simulations, under the key it names)."""
    return _sizes(spec, params)[1]


WALK_STEP_WORK = 1 / 20  # a walk sub-step (a few (M,) operations) against a NATS decision


def _sizes(spec: Spec, params: Params) -> tuple[int, dict[str, float]]:
    key = (
        spec,
        visible_source(spec, params),
        programs.param_shapes(params),
        bool(jax.config.jax_enable_x64),
    )
    if key not in _BYTES:
        env = make(spec, params)
        state = jax.eval_shape(env.init, jax.random.PRNGKey(0), params)
        nbytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state))
        isz = jnp.dtype(jnp.result_type(float)).itemsize
        rec = spec.T * (4 * 4 + (1 + spec.J) * isz)
        A = env.sensor.table.cells.shape[0]
        temp = 16 * A
        if env.sensor.hints.temp_floats is not None:  # the sensor's own temporaries
            temp += env.sensor.hints.temp_floats(spec)
        work = {"grid.n1": spec.M / 256, "sbl.em_iters": spec.em_iters / 30}
        if spec.motion == "walk":
            work["world.max_steps"] = 1 + spec.max_steps * WALK_STEP_WORK
        extra = 0
        sizes = env.policy.sizes
        if sizes is not None:
            bm = env.sensor.model
            if bm.running:  # an agent's statistics: its running sums, or T gathered rows
                stats = jax.eval_shape(lambda: bm.empty(jnp.result_type(float)))
                stats_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(stats))
                row_bytes = 0
            elif bm.stats == "cells":
                stats_bytes, row_bytes = 2 * (spec.M + 1) * isz, 0
            else:  # RowStats: a row of M cells and its reading
                row_bytes = (spec.M + 1) * isz
                stats_bytes = spec.T * row_bytes
            name, w, b = sizes(spec, stats_bytes, row_bytes)
            work[name] = w
            extra = b * (spec.J if spec.mode == "sync" else 1)  # sync: every agent at once
        work = {k: max(1.0, f) for k, f in work.items()}
        _BYTES[key] = (2 * nbytes + rec + temp * isz + extra, work)
    return _BYTES[key]


_BYTES: dict = {}  # bytes_per_trial's cache


def _plans(spec: Spec, params: list[Params], trials: int, memory_mb: float | None) -> list:
    """(visible source, cell indices, padded cell slots, trials per chunk) of each program
    run_cells runs for these cells (see there)."""
    chunk = programs.hints(spec).trial_chunk
    # Travel settings batched (programs.SHARED) only where every cell travels and they
    # differ: cells that share them keep the plain program (no new compile for a number).
    values = {tuple(float(getattr(p, f)) for f in programs.SHARED) for p in params}
    travel = len(values) > 1 and all(programs.has_travel(p) for p in params)
    groups: dict[tuple, list[int]] = {}
    for c, p in enumerate(params):
        fields = programs.UNBATCHED + (() if travel else programs.SHARED)
        shared = tuple(float(getattr(p, f)) for f in fields)
        alone = (c,) if chunk is not None else ()  # Hints.trial_chunk: one cell at a time
        groups.setdefault((visible_source(spec, p),) + shared + alone, []).append(c)
    plans = []
    for (visible, *_), idx in groups.items():
        slots = idx + idx[-1:] * ((1 << (len(idx) - 1).bit_length()) - len(idx))
        per_chunk, fit = trials, None
        if memory_mb is not None:
            fit = int(memory_mb * 2**20 // (len(slots) * bytes_per_trial(spec, params[idx[0]])))
            per_chunk = max(1, min(trials, fit))
        n_dev = jax.local_device_count()
        if chunk is not None and per_chunk >= chunk:
            # `chunk` trials on each device, whatever the device count (memory allowing):
            # a trial's batch shape, so its float32 rounding, depends on neither.
            per_chunk = chunk * n_dev if fit is None or fit >= chunk * n_dev else chunk
        if n_dev > 1:  # round chunks up to whole devices; the extra trials are cut
            per_chunk = -(-per_chunk // n_dev) * n_dev
        plans.append((visible, idx, slots, per_chunk, travel))
    return plans


def _simulations(spec: Spec, params: list[Params], seeds: list[int] | None):
    """(the cells to simulate, each cell's index among them). Where the spec records both
    estimates (Spec.estimate None: Record's full, partial and found stacked (2,), policy
    and llr), cells that differ only in the estimate (Params.llr) and share their seed
    are one simulation; otherwise every cell is its own."""
    if spec.estimate is not None:
        return list(range(len(params))), list(range(len(params)))
    sims: dict = {}
    of = []
    for c, p in enumerate(params):
        leaves = jax.tree.leaves(p._replace(llr=False))
        key = (None if seeds is None else seeds[c],) + tuple(
            (np.asarray(x).dtype.str, np.asarray(x).tobytes()) for x in leaves
        )
        of.append(sims.setdefault(key, len(sims)))
    first = {i: c for c, i in reversed(list(enumerate(of)))}
    return [first[i] for i in range(len(sims))], of


def compile_cells(
    spec: Spec,
    params: list[Params],
    trials: int,
    memory_mb: float | None = None,
    seeds: list[int] | None = None,
) -> float:
    """Compiles (or finds) the programs run_cells(spec, params, seeds, trials, memory_mb)
    will run, without running them; returns the seconds spent. Safe to call from a
    thread (XLA compiles outside the GIL): the launcher compiles a sweep's programs
    side by side, and the next group's while the current one runs."""
    t0 = time.perf_counter()
    params = [params[c] for c in _simulations(spec, params, seeds)[0]]
    for visible, _, slots, per_chunk, travel in _plans(spec, params, trials, memory_mb):
        stacked = programs.stack_params([params[c] for c in slots], travel)
        programs.program(spec, len(slots), per_chunk, stacked, visible)
    return time.perf_counter() - t0


def run_cells(
    spec: Spec,
    params: list[Params],
    seeds: list[int],
    trials: int,
    progress=None,
    memory_mb: float | None = None,
) -> list[CellResult]:
    """Runs every trial of several cells that share `spec` (see `_run_cells`). A spec
    that records both estimates (Spec.estimate None, `_simulations`) simulates the two
    cells of a pair once and gives each its estimate's scores (and half the times).
    `nats_jax.run_cells` (`api.run_cells`) checks its arguments first."""
    sims, of = _simulations(spec, params, seeds)
    if spec.estimate is not None:
        return _run_cells(spec, params, seeds, trials, progress, memory_mb)
    res = _run_cells(spec, [params[c] for c in sims], [seeds[c] for c in sims], trials,
                     progress, memory_mb)  # fmt: skip
    out = []
    for c, i in enumerate(of):
        r, n, e = res[i], of.count(i), int(bool(params[c].llr))
        rec = r.records._replace(
            full=r.records.full[..., e], partial=r.records.partial[..., e],
            found=r.records.found[..., e],
        )  # fmt: skip
        out.append(r._replace(records=rec, compile_s=r.compile_s / n, run_s=r.run_s / n))
    return out


def _run_cells(
    spec: Spec,
    params: list[Params],
    seeds: list[int],
    trials: int,
    progress=None,
    memory_mb: float | None = None,
) -> list[CellResult]:
    """Runs every trial of several cells that share `spec` as one compiled program per
    visibility source (vmap over cells, vmap over trials, scan over events).

    Cells are grouped by `visible_source` (latency > 0, drops) so that each runs the
    program it would run alone, and by the SHARED travel settings (the same program,
    run once per group) unless every cell has a travel term (then they are batched
    too, `programs.has_travel`: a tuning study's proposals run as one program run).
    A group's cell axis is padded to a power of two with copies of its last cell
    (results cut), so that groups of 5 and 8 cells, or a resumed sweep's leftovers,
    share one compiled program. Trials run in chunks when the whole batch would need
    more than `memory_mb` of device memory (estimated by `bytes_per_trial`); trial i
    keeps its key fold_in(PRNGKey(seed), i), and nothing in a trial depends on the
    batch shape, so chunked, batched, padded and plain runs give identical arrays
    (a sensor with `Hints.trial_chunk`: one cell at a time, chunks of that many trials
    per device, where its float32 matrix products round by the batch shape; the pyramid path
    is batch-invariant to the bit). progress(done, total) is called on the host between
    chunks.
    """
    plans = _plans(spec, params, trials, memory_mb)
    n = n_steps(spec)
    per_trial = n // programs.chunk_steps(spec)
    total = sum(-(-trials // pc) * per_trial for *_, pc, _ in plans)
    done = 0
    results: list = [None] * len(params)
    for visible, idx, slots, per_chunk, travel in plans:
        stacked = programs.stack_params([params[c] for c in slots], travel)
        fresh = not programs.is_cached(spec, len(slots), per_chunk, stacked, visible)
        prog = programs.program(spec, len(slots), per_chunk, stacked, visible)
        stacked = jax.device_put(stacked, prog.shared_sharding)
        t0 = time.perf_counter()
        parts = []
        for start in range(0, trials, per_chunk):
            # The last chunk is filled up with trials past the end, then cut.
            keys = jnp.stack([trial_keys(seeds[c], per_chunk, start) for c in slots])
            state = prog.init(jax.device_put(keys, prog.trial_sharding), stacked)
            out = []
            for _ in range(n // prog.chunk):
                state, rec = prog.run(state, stacked)
                out.append(rec)
                done += 1
                if progress is not None:
                    jax.block_until_ready(rec)
                    progress(done, total)
            rec = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=2), *out)
            rec = jax.tree.map(np.asarray, prog.finish(rec, stacked))
            for j in range(len(idx)):  # a bad decision refuses the run (nats_jax.checks)
                A = prog.env.policy.table.cells.shape[0]
                checks.refuse(
                    cell_spec(spec, params[idx[j]]), np.asarray(state.check[j, : trials - start]),
                    start, A,
                )  # fmt: skip
            parts.append(jax.tree.map(lambda x, n=trials - start: x[:, :n], rec))
        rec = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *parts)
        run_s = time.perf_counter() - t0
        for j, c in enumerate(idx):
            r = jax.tree.map(lambda x, j=j: x[j], rec)
            r = r._replace(travel=r.travel[..., : min(spec.J, int(params[c].n_agents))])
            results[c] = CellResult(
                r, prog.compile_s / len(idx) if fresh else 0.0, run_s / len(idx), trials * spec.T
            )
    return results


def cell_spec(spec: Spec, params: Params) -> Spec:
    """The spec of one cell of a program for several policies (Spec.policy a tuple,
    Params.policy the cell's index into it): its own policy's; otherwise `spec`."""
    if not isinstance(spec.policy, tuple):
        return spec
    return dataclasses.replace(spec, policy=spec.policy[int(params.policy)])


def run_cell(
    spec: Spec,
    params: Params,
    seed: int,
    trials: int,
    progress=None,
    memory_mb: float | None = None,
) -> CellResult:
    """Runs every trial of one cell (see `run_cells`)."""
    return run_cells(spec, [params], [seed], trials, progress, memory_mb)[0]


def progress_bar(enabled: bool, desc: str, unit: str = "step"):
    """A `progress(done, total)` callback for `run_cells` drawing a tqdm bar on stderr
    (shown after 2 s), with `.close()`; None when not enabled."""
    if not enabled:
        return None
    import sys

    from tqdm import tqdm

    bar = tqdm(total=None, desc=desc, unit=unit, delay=2.0, file=sys.stderr, leave=False)

    def update(done: int, total: int):
        bar.total, bar.n = total, done
        bar.refresh()

    update.close = bar.close
    return update
