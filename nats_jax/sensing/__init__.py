"""Sensors: what differs between sensing models, as values the event loop is handed.

A sensor module exposes `make(spec, grid, visibility=None) -> Sensor`, like a policy
module: the built-ins are `nats_jax.sensing.pyramid` (model §2) and
`nats_jax.sensing.region` (model §11); any importable module with the same `make` is
a user's sensor (`sensing=<dotted.module>`, see `load`). The event loop
(`nats_jax.simulate`), the runner and the program cache ask the sensor and never
compare its name.

A `Sensor` is the world side: its action table, how the world answers an action
(`measure`), the distances every metre of travel is taken from (`Sensor.travel`: the
loop's durations, NATS's travel term, CAST's imagined costs), and hints for the runner
(`Hints`). Its `BeliefModel` is the inference side: the sufficient statistics a belief
keeps of the readings (how one measurement adds to the running sums, how the
statistics of a set of measurements are gathered from the history), the SBL posterior
of those statistics, its Thompson draw, model §4 / 11's expected error of every action
and IG's information of every action. Policies are built on a sensor
(`nats_jax.policies`), so one NATS decision path (draw, binarize, expected error,
choice) serves every sensor.

Statistics come in families (`BeliefModel.stats`): "cells", per-cell sums `CellStats`
(prec, hy) (M,) each, what one-hot rows need (model §3's diagonal form); "rows", the
readings' rows and values `RowStats` (Z (R, M), u (R,)), whitened (model §11's dense
form). A policy whose belief reads per-cell sums (BinTS, RSI, the llr estimate)
declares `needs="cells"` and a sensor of another family is refused in one place,
`require`.

All functions are pure and un-jitted; the simulator vmaps them over agents and trials.
"""

from __future__ import annotations

import importlib
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import reward
from nats_jax.checks import module_make
from nats_jax.types import BeliefVar, Params, Spec
from nats_jax.world import ActionTable, Grid

BUILTIN = ("pyramid", "region")  # modules of this package (conf/sensing/ has a file each)


class CellStats(NamedTuple):
    """Per-cell sufficient statistics of one-hot readings (model §3, diagonal form)."""

    prec: jax.Array  # (M,) sum of 1/s over the readings of each cell
    hy: jax.Array  # (M,) sum of y/s


class RowStats(NamedTuple):
    """Dense-row statistics (model §11): the readings' rows and values over the noise
    standard deviation; rows of readings not seen (or not made yet) are zero."""

    Z: jax.Array  # (R, M) rows x / sqrt(s)
    u: jax.Array  # (R,) readings y / sqrt(s)


class History(NamedTuple):
    """The measurement history as the loop keeps it (T rows, in completion order; rows
    not yet written have weight 0)."""

    action: jax.Array  # int32 (T,) the action of measurement t
    w: jax.Array  # (T, Q) 1/s per slot of its reading (0: invalid slot, or no reading)
    wy: jax.Array  # (T, Q) y/s per slot


# ---- the contracts of the callable fields (`Sensor`, `Hints`, `BeliefModel`) --------
# Shapes: M cells, A actions, Q slots of one reading, B bands, T history rows.
class Measure(Protocol):
    """measure(key, beta, a, params) -> (slot, band, valid, y), (Q,) each: the world's
    reading of action a (int32 ()) under the signal beta (M,): slot int32 (what the
    reading's statistics are added under, `BeliefModel.add`: the cell for one-hot
    readings, M for an invalid slot), band int32, valid bool, y float."""

    def __call__(self, key: jax.Array, beta: jax.Array, a: jax.Array, params: Params) -> tuple: ...


class Distances(Protocol):
    """distances(pos) -> (A,): metres from cell pos (int32 ()) to each action's standing
    cell, every metre of travel (`Sensor.travel`); any metric the sensor likes."""

    def __call__(self, pos: jax.Array) -> jax.Array: ...


class PointActions(Protocol):
    """point() -> (Sensor, int32 (M,)): point sensing, a sensor whose action m[c] reads
    cell c alone at band 0."""

    def __call__(self) -> tuple[Sensor, jax.Array]: ...


class Render(Protocol):
    """render(a) -> bool (M,): the cells action a (int32 ()) senses."""

    def __call__(self, a: jax.Array) -> jax.Array: ...


class OnTable(Protocol):
    """on_table(table) -> Sensor: the same model over another table of one-hot views (a
    policy's own table)."""

    def __call__(self, table: ActionTable) -> Sensor: ...


class AgentRead(Protocol):
    """agent_read(key, beta, a, params, agent, pos) -> (cells, var, valid, y), (Q,)
    each: `agent`'s (int32 ()) reading of action a standing at cell pos, each slot with
    its own variance var."""

    def __call__(
        self, key: jax.Array, beta: jax.Array, a: jax.Array, params: Params,
        agent: jax.Array, pos: jax.Array,
    ) -> tuple: ...  # fmt: skip


class AgentCandidates(Protocol):
    """agent_candidates(agent, pos, params) -> (cells, var, valid), (A, Q) each: the
    actions as `agent` reads them from cell pos (per-cell statistics)."""

    def __call__(self, agent: jax.Array, pos: jax.Array, params: Params) -> tuple: ...


class AgentPace(Protocol):
    """agent_pace(agent, params) -> (): `agent`'s travel time per metre (model §6)."""

    def __call__(self, agent: jax.Array, params: Params) -> jax.Array: ...


class TempFloats(Protocol):
    """temp_floats(spec) -> int: the extra per-trial temporaries, in floats (the
    runner's memory estimate)."""

    def __call__(self, spec: Spec) -> int: ...


class EmptySums(Protocol):
    """empty(dtype) -> sums: the running sums before any reading (`EMPTY` for a model
    without running sums)."""

    def __call__(self, dtype: Any) -> Any: ...


class AddReading(Protocol):
    """add(cells, w, wy) -> sums: what one reading adds to the running sums (added leaf
    by leaf); cells int32 (Q,) its slots, w (Q,) 1/s per slot (0: invalid), wy (Q,) y/s."""

    def __call__(self, cells: jax.Array, w: jax.Array, wy: jax.Array) -> Any: ...


class Pooled(Protocol):
    """pooled(sums, hist, n_rows, n_done=None) -> stats: the statistics of the first
    n_done (int32 ()) readings of all agents (None: all completed; `sums` are theirs),
    from the running sums or the history's first n_rows (int) rows."""

    def __call__(self, sums: Any, hist: History, n_rows: int, n_done: Any = None) -> Any: ...


class Gather(Protocol):
    """gather(hist, seen, n_rows) -> stats: the statistics of the readings seen (bool
    (T,)) among the history's first n_rows (int) rows."""

    def __call__(self, hist: History, seen: jax.Array, n_rows: int) -> Any: ...


class Posterior(Protocol):
    """posterior(s1, s2, params) -> posterior pytree: SBL's posterior (model §3) of the
    statistics' two fields (`CellStats` prec, hy; `RowStats` Z, u)."""

    def __call__(self, s1: Any, s2: Any, params: Params) -> Any: ...


class Mean(Protocol):
    """mean(post) -> (M,): the posterior mean."""

    def __call__(self, post: Any) -> jax.Array: ...


class Draw(Protocol):
    """draw(key, post, stats) -> (M,): a Thompson sample of the posterior (not
    binarized)."""

    def __call__(self, key: jax.Array, post: Any, stats: Any) -> jax.Array: ...


class ExpectedError(Protocol):
    """expected_error(bt, post, stats, var) -> (A,): model §4 / 11's L(a) of every
    action under the Thompson sample bt (M,), band variances var (B,)."""

    def __call__(self, bt: jax.Array, post: Any, stats: Any, var: jax.Array) -> jax.Array: ...


class Information(Protocol):
    """information(post, stats, var) -> (A,): IG's information of every action (model
    §5), band variances var (B,)."""

    def __call__(self, post: Any, stats: Any, var: jax.Array) -> jax.Array: ...


class Fixed(Protocol):
    """fixed(post, stats) -> posterior: the posterior of `stats` with the prior
    variances Gamma of `post` held fixed (one E-step; model §15's frozen-Gamma model)."""

    def __call__(self, post: Any, stats: Any) -> Any: ...


class Hints(NamedTuple):
    """What the runner, the program cache and the tables need to know of a sensor
    (instead of its name). The defaults suit a cheap sensor with running sums."""

    trial_chunk: int | None = None  # run cells one at a time in chunks of this many
    #                                 trials per device (fewer: all of them; None: any batch)
    row_buckets: bool = False  # steps read only the history rows that can be filled by
    #                            then (Simulator.segments); a trial runs as one chunk
    temp_floats: TempFloats | None = None  # extra per-trial temporaries (None: none)
    band_scale: bool = True  # readings follow the world's band variances (model §2); False:
    #                          the cell's band_scale does not apply and tables show none


class BeliefModel(NamedTuple):
    """The inference side of a sensor: statistics, posterior, draw, expected error.

    `stats` names the statistics' family ("cells": CellStats, "rows": RowStats). A
    model with running sums (`running`) keeps them per agent and pooled in the loop's
    state; one without gathers its statistics from the history (which the loop then
    keeps). Each callable field's signature and shapes are its contract's (`Pooled`,
    `Posterior`, ...); var (B,) in them is the band variances the belief assumes (a
    policy's `belief_var`: the sensor's, or nats_flat's band-0 for all)."""

    stats: str  # "cells" | "rows": the family of statistics
    running: bool  # statistics are running sums (add, pooled) rather than history reads
    empty: EmptySums  # the running sums before any reading (EMPTY when none)
    add: AddReading  # what one reading adds to the sums
    pooled: Pooled  # the statistics of all agents' readings
    gather: Gather  # the statistics of the readings seen, from the history
    posterior: Posterior  # SBL's posterior of the statistics (model §3)
    mean: Mean  # its mean
    draw: Draw  # its Thompson sample
    expected_error: ExpectedError  # L(a) of every action, model §4 / 11
    information: Information  # IG's information of every action (model §5)
    fixed: Fixed | None = None  # the posterior with Gamma held (None: none)


class Sensor(NamedTuple):
    """A sensing model: actions, how the world answers one, and its belief model.

    Each callable field's signature and shapes are its contract's (`Measure`,
    `Distances`, ...: the Protocol its field is annotated with). A reading of band b
    enters the statistics with weight 1 / var[b], var a policy's `belief_var(params)`.

    Per agent. The loop and the policies ask every sensor by agent and position, with
    the methods below (`reading`, `candidates`, `valid_actions`, `expected_error`,
    `candidate_sum`, `uniform_action`, `time_per_metre`, `travel`): `valid_actions` is
    the one mask of an agent's actions, `travel` the one source of its metres and task
    durations. A sensor whose agents differ (model §13's teams; any user's sensor)
    supplies up to three hooks: `agent_read`, its agents' readings with their own
    variances; `agent_candidates`, each agent's candidate actions where it stands
    (per-cell statistics, a posterior (mu, var, gamma) as `pyramid.cells_model`'s);
    `agent_pace`, its agents' travel time per metre. Without them (the built-in pyramid
    and region, examples/disc_sensor.py) every agent reads `measure` with the belief's
    band variances, its candidates are the table's, and travels at `sim.speed`.
    """

    name: str  # the module that made it (for messages; the loop never tests it)
    grid: Grid
    table: ActionTable  # the candidate actions: cells, bands, validity, where the agent stands
    slots: int  # Q: history slots of one reading
    measure: Measure  # the world's reading of an action
    belief_var: BeliefVar  # the variances a belief assumes by default
    distances: Distances  # metres to each action's standing cell: every metre of travel
    model: BeliefModel
    hints: Hints = Hints()
    point: PointActions | None = None  # point sensing (None: no single-cell actions)
    render: Render | None = None  # the cells an action senses
    on_table: OnTable | None = None  # the same model over another one-hot table
    agent_read: AgentRead | None = None  # per-agent readings (None: `measure`, the
    #                                      belief's band variances)
    agent_candidates: AgentCandidates | None = None  # per-agent candidates (None: the
    #                                                  table's, for every agent and cell)
    agent_pace: AgentPace | None = None  # per-agent travel time per metre (None:
    #                                      params.inv_speed for every agent)

    # ---- per agent: what the loop and the policies call (hooks or the table's) ----
    def reading(self, key, beta, a, params, agent, pos, var):
        """`agent`'s reading of action a under beta standing at cell pos, as a belief
        weighs it: (cells (Q,), w (Q,), y (Q,)), w = 1/variance on valid slots (the
        reading's own variance, `agent_read`, else var[band], var (B,) the belief's
        band variances) and y after model §13's detector (readings at most
        noise.detect_threshold read 0). The loop's completions and CAST's imagined
        steps read with it."""
        if self.agent_read is None:
            cells, band, valid, y = self.measure(key, beta, a, params)
            s = var[band]
        else:
            cells, s, valid, y = self.agent_read(key, beta, a, params, agent, pos)
        w = jnp.where(valid, 1.0 / s, 0.0)
        return cells, w, jnp.where(y <= params.detect_threshold, 0.0, y)

    def candidates(self, agent, pos, params, var):
        """(cells, var, valid) (A, Q): the actions as `agent` reads them from cell pos
        (`agent_candidates`; else the table's slots with variances var[band])."""
        if self.agent_candidates is None:
            tab = self.table
            return jnp.asarray(tab.cells), var[jnp.asarray(tab.band)], jnp.asarray(tab.valid)
        return self.agent_candidates(agent, pos, params)

    def valid_actions(self, agent, pos, params):
        """bool (A,): the actions `agent` may take standing at cell pos."""
        if self.agent_candidates is None:
            return jnp.asarray(self.table.any_valid)
        return jnp.any(self.agent_candidates(agent, pos, params)[2], axis=-1)

    def expected_error(self, bt, post, stats, var, agent, pos, params):
        """(A,) model §4 / 11's L(a) of `agent`'s candidates at cell pos under the
        Thompson sample bt: the belief model's (`BeliefModel.expected_error`, band
        variances var (B,)), or over `agent_candidates`' slots with their own variances
        (`candidate_error`)."""
        if self.agent_candidates is None:
            return self.model.expected_error(bt, post, stats, var)
        c, s, ok = self.agent_candidates(agent, pos, params)
        return candidate_error(bt, post, stats, c, s, ok)

    def candidate_sum(self, x, agent, pos, params):
        """(A,): the sum of x (M,) over the valid slots' cells of each of `agent`'s
        candidates at cell pos (the table's: `view_sum`, the pyramid's stencil; else a
        gather over `agent_candidates`' slots, `reward.fixed_sum`)."""
        if self.agent_candidates is None:
            tab = self.table
            return view_sum(self.grid, tab._replace(band=np.zeros_like(tab.band)), 1)(x[:, None])
        c, _, ok = self.agent_candidates(agent, pos, params)
        got = jnp.append(x, jnp.zeros((), x.dtype))[jnp.where(ok, c, self.grid.M)]
        return reward.fixed_sum(jnp.where(ok, got, 0.0))

    def uniform_action(self, key, valid, draw=None):
        """int32 (): a uniform draw among an agent's valid actions, valid (A,) its
        `valid_actions`. The table's (the same for every agent): one uniform index
        into the list of its valid actions (`jax.random.randint`; valid is that list's
        mask); per-agent candidates: draw(key, valid), by default the first maximum of
        a uniform per valid action."""
        if self.agent_candidates is None:
            ok = np.flatnonzero(self.table.any_valid)
            # A table without valid actions is refused at validation; shapes kept legal.
            choices = jnp.asarray((ok if ok.size else np.zeros(1)).astype(np.int32))
            return choices[jax.random.randint(key, (), 0, choices.shape[0])]
        if draw is not None:
            return draw(key, valid)
        u = jax.random.uniform(key, valid.shape)
        return reward.argmax_first(jnp.where(valid, u, -1.0))

    def time_per_metre(self, agent, params):
        """(): `agent`'s travel time per metre (model §6; `agent_pace`, else
        params.inv_speed)."""
        if self.agent_pace is None:
            return params.inv_speed
        return self.agent_pace(agent, params)

    def travel(self, agent, pos, a, params, jitter=0.0):
        """(metres, duration) of action a for `agent` standing at cell pos: the one
        place travel is computed (the loop's tasks and the environment's cost,
        `Simulator.task`; NATS's travel term; CAST's imagined steps). metres =
        `distances(pos)[a]` (the sensor's own: straight-line for the built-ins, any
        metric for a user's); duration = sense_time (1 + params.jitter u) + metres x
        `time_per_metre(agent)` (model §6), u = jitter in [-1, 1] the task's draw (0:
        the mean duration, CAST's). a: int32 () or any array of actions; None: all A
        actions, (A,) each."""
        d = self.distances(pos)
        metres = d if a is None else d[a]
        pace = self.time_per_metre(agent, params)
        return metres, params.sense_time * (1.0 + params.jitter * jitter) + metres * pace


class SensorError(ValueError):
    """A sensing name that names no built-in and no module with a valid `make`."""


def module_name(name: str) -> str:
    """The module of sensor `name`: a built-in's, or `name` itself (a user's)."""
    return f"nats_jax.sensing.{name}" if name in BUILTIN else name


def load(spec, grid: Grid, visibility=None) -> Sensor:
    """`make(spec, grid, visibility)` of the module of `spec.sensing`; SensorError (one
    line naming the module) when it cannot be imported, has no `make`, or its `make`
    returns something that is not a Sensor."""
    if getattr(spec, "team", None) is not None:  # a team replaces the sensing (model §13)
        return importlib.import_module("nats_jax.sensing.team").make(spec, grid, visibility)
    name = module_name(spec.sensing)
    _, make = module_make(
        name, "sensor", SensorError, "make(spec, grid, visibility=None) -> Sensor"
    )
    try:
        sensor = make(spec, grid, visibility)
    except SensorError:
        raise
    except Exception as e:
        raise SensorError(
            f"sensor module {name!r}: make(spec, grid, visibility) failed ({type(e).__name__}: {e})"
        ) from None
    if not (
        isinstance(sensor, Sensor)
        and isinstance(sensor.table, ActionTable)
        and isinstance(sensor.model, BeliefModel)
    ):
        raise SensorError(
            f"sensor module {name!r}: make(spec, grid, visibility) returned "
            f"{type(sensor).__name__}, not a nats_jax.sensing.Sensor"
        )
    if sensor.agent_candidates is not None and sensor.model.stats != "cells":
        raise SensorError(
            f"sensor module {name!r}: agent_candidates needs per-cell statistics "
            f"(model.stats 'cells'), not {sensor.model.stats!r}"
        )
    return sensor


def require(sensor: Sensor, needs: str | None, what: str):
    """The one check of a policy's (or estimate's) declared statistics family against
    the sensor's: SensorError in one line on a mismatch."""
    if needs is not None and needs != sensor.model.stats:
        raise SensorError(
            f"{what} needs per-{needs[:-1]} statistics ({needs!r}); sensor "
            f"{sensor.name!r} keeps {sensor.model.stats!r} statistics"
        )


def check_sensor(sensor: Sensor, spec, params) -> None:
    """The one check of a user's sensor before any work: its action table (shapes,
    dtypes, cells in [0, M] and inside the grid on valid slots, bands of its belief
    variances, positions on the grid), `belief_var(params)` (a finite vector > 0) and
    `measure` (traced once as the program traces it: a tuple of `slots` slots, integer
    slot and band, bool validity, float readings; then run once, batched, on a world
    with one target for every valid action, up to 4,096: slots and bands in range,
    finite readings). SensorError (one line naming the module and the first problem).
    Readings that turn non-finite later are flagged in the program (`checks.decide`,
    READING). Called once, from `config.validate`, for sensors that are not built-in."""
    name = module_name(spec.sensing)
    M = sensor.grid.M

    def bad(what):
        raise SensorError(f"sensor module {name!r}: {what}")

    tab = sensor.table
    arrays = {f: np.asarray(getattr(tab, f)) for f in tab._fields}
    cells, band, valid = arrays["cells"], arrays["band"], arrays["valid"]
    if cells.ndim != 2 or cells.shape[0] < 1:
        bad(f"table.cells has shape {cells.shape}, not (A, Q) with A >= 1 actions")
    A, Q = cells.shape
    for f, kind, shape in (
        ("cells", "integer", (A, Q)), ("band", "integer", (A, Q)), ("valid", "bool", (A, Q)),
        ("any_valid", "bool", (A,)), ("pos", "integer", (A,)),
    ):  # fmt: skip
        x = arrays[f]
        ok = x.dtype == np.bool_ if kind == "bool" else np.issubdtype(x.dtype, np.integer)
        if not ok or x.shape != shape:
            bad(f"table.{f} is {x.dtype} {x.shape}, not a {kind} array of shape {shape}")
    R = sensor.slots  # history slots of one reading (Q for one-hot views)
    if not isinstance(R, int) or isinstance(R, bool) or R < 1:
        bad(f"slots={R!r}, not an integer >= 1 (the history slots of one reading)")
    var = _call(bad, "belief_var(params)", sensor.belief_var, params)
    var = _float_vector(bad, "belief_var(params)", var)
    B = var.shape[0]
    if not (np.all(np.isfinite(var)) and np.all(var > 0)):
        bad(f"belief_var(params) returned {var.tolist()}, not finite variances > 0")
    _in_range(bad, "table.cells", cells, valid, 0, M, f"[0, {M - 1}] (M={M} marks an invalid slot)")
    _in_range(bad, "table.band", band, valid, 0, B, f"[0, {B - 1}], its belief_var's bands")
    if np.any((cells < 0) | (cells > M)):
        a, q = np.argwhere((cells < 0) | (cells > M))[0]
        bad(f"table.cells[{a}, {q}] = {cells[a, q]} on an invalid slot; allowed: [0, {M}]")
    pos = arrays["pos"]
    if np.any((pos < 0) | (pos >= M)):
        a = int(np.flatnonzero((pos < 0) | (pos >= M))[0])
        bad(f"table.pos[{a}] = {pos[a]}, not a cell of the grid [0, {M - 1}]")
    empty = arrays["any_valid"] & ~valid.any(axis=1)
    if empty.any():
        a = int(np.flatnonzero(empty)[0])
        bad(f"table.any_valid[{a}] is true for an action with no valid slot")
    if not arrays["any_valid"].any():
        return  # a grid with no action: refused by the caller, naming the grid
    a = int(np.flatnonzero(arrays["any_valid"])[0])
    f = jnp.result_type(float)
    beta = jnp.zeros(M, f).at[cells[a][valid[a]][0]].set(params.mu_s)
    key = jax.random.PRNGKey(0)
    args = (key, beta, jnp.int32(a), params)
    label = "measure(key, beta, action, params)"
    shapes = _call(bad, label, lambda *x: jax.eval_shape(sensor.measure, *x), *args)
    want = f"a tuple (slot, band, valid, y) of shape ({R},) each: int32, int32, bool, float"
    if not (isinstance(shapes, tuple) and len(shapes) == 4):
        bad(f"{label} returned {type(shapes).__name__}, not {want}")
    kinds = ("integer", "integer", "bool", "float")
    for x, kind in zip(shapes, kinds):
        dtype, shape = getattr(x, "dtype", None), getattr(x, "shape", None)
        ok = dtype is not None and (
            dtype == jnp.bool_ if kind == "bool" else jnp.issubdtype(dtype, jnp.floating)
            if kind == "float" else jnp.issubdtype(dtype, jnp.integer)
        )  # fmt: skip
        if not ok or shape != (R,):
            got = ", ".join(f"{getattr(y, 'dtype', type(y).__name__)} {getattr(y, 'shape', '')}"
                            for y in shapes)  # fmt: skip
            bad(f"{label} returned ({got}), not {want}")
    # The readings of (up to 4,096 of) the valid actions, one batched call.
    acts = np.flatnonzero(arrays["any_valid"])[:4096].astype(np.int32)
    keys = jax.random.split(key, acts.size)
    run = jax.vmap(sensor.measure, in_axes=(0, None, 0, None))
    out = _call(bad, label, run, keys, beta, jnp.asarray(acts), params)
    slot, b, ok, y = (np.asarray(x) for x in out)
    # A slot is the cell a one-hot reading adds to, or the action a row reading is kept
    # under (BeliefModel.stats "rows").
    top = M if sensor.model.stats == "cells" else A
    for what, x, hi in ((f"{label}'s slot", slot, top), (f"{label}'s band", b, B)):
        wrong = ok & ((x < 0) | (x >= hi))
        if wrong.any():
            i, q = (int(j) for j in np.argwhere(wrong)[0])
            bad(
                f"{what} of action {acts[i]} is {x[i, q]} on valid slot {q}; allowed: [0, {hi - 1}]"
            )
    wrong = ok & ~np.isfinite(y)
    if wrong.any():
        i, q = (int(j) for j in np.argwhere(wrong)[0])
        bad(f"{label} of action {acts[i]} read {y[i, q]} on valid slot {q}, not a finite reading")


def _call(bad, label, fn, *args):
    try:
        return fn(*args)
    except SensorError:
        raise
    except Exception as e:  # the sensor's own code: one line naming it, not a traceback
        text = str(e).strip().splitlines()
        bad(f"{label} raised {type(e).__name__}: {text[0] if text else ''}")


def _float_vector(bad, label, x):
    dtype, shape = getattr(x, "dtype", None), getattr(x, "shape", None)
    if dtype is None or not jnp.issubdtype(dtype, jnp.floating) or len(shape) != 1 or not shape[0]:
        bad(f"{label} returned {dtype or type(x).__name__} {shape or ''}, not a float vector (B,)")
    return np.asarray(x)


def _in_range(bad, label, x, valid, lo, hi, allowed):
    out = valid & ((x < lo) | (x >= hi))
    if out.any():
        a, q = (int(i) for i in np.argwhere(out)[0])
        where = f"[{a}, {q}]" if x.shape[0] > 1 else f"[{q}]"
        bad(f"{label}{where} = {x[a, q]} on a valid slot; allowed: {allowed}")


def options(spec) -> dict:
    """The sensor's own keys (`sensing.<key>` other than kind) as a dict."""
    return dict(spec.sensor_options)


def scatter(M, cells, vals):
    """Sum vals into M cells; index M (invalid slot) is dropped. The cells of one view
    are distinct, so for one view no two values meet and the result is exact."""
    return jnp.zeros(M + 1, vals.dtype).at[cells.reshape(-1)].add(vals.reshape(-1))[:M]


def gather_sum(table: ActionTable):
    """f(tab (M, B)) -> (A,): sum over each action's valid slots of tab[cell, band], by a
    gather over the (A, Q) slots (any one-hot table; slower than the pyramid stencil)."""
    cells = jnp.asarray(np.where(table.valid, table.cells, 0))
    band, valid = jnp.asarray(table.band), jnp.asarray(table.valid)

    def view_sum(tab):
        return jnp.sum(jnp.where(valid, tab[cells, band], 0.0), axis=-1)

    return view_sum


def table_distances(grid: Grid, table: ActionTable):
    """f(pos) -> (A,) straight-line metres from cell `pos` to each action's standing cell
    `table.pos` (a gather; the built-in sensors' `distances`). sqrt(dx dx + dy dy)
    elementwise: the same bits in any batch (a jitted sum over the two axes can round
    otherwise)."""
    x, y = (jnp.asarray(grid.xy[:, i]) for i in (0, 1))
    at = jnp.asarray(table.pos)

    def dist(pos):
        dx, dy = x[at] - x[pos], y[at] - y[pos]
        return jnp.sqrt(dx * dx + dy * dy)

    return dist


def view_sum(grid: Grid, table: ActionTable, n_bands: int):
    """f(tab (M, B)) -> (A,): the sum over each action's valid slots of tab[cell, band]:
    the stencil of `reward.make_view_sum` for the pyramid views, else `gather_sum`."""
    try:
        return reward.make_view_sum(table, grid, n_bands)
    except ValueError:  # not the 4 M pyramid views
        return gather_sum(table)


def candidate_error(bt, post, stats, cells, var, valid):
    """model §4's L (A,) of actions whose valid slots read cells (A, Q) with variances
    var (A, Q) (one-hot readings, per-cell statistics, Gamma = post[2] fixed):
    sum_m cur_m + sum_q delta[c_q, s_q]."""
    gamma = post[2]
    P = 1.0 / gamma + stats.prec
    pad = lambda x, v: jnp.append(x, jnp.asarray(v, x.dtype))  # noqa: E731 - cell M
    c = jnp.where(valid, cells, bt.shape[0])
    d = reward._delta(pad(bt, 0.0)[c], pad(stats.hy, 0.0)[c], pad(P, 1.0)[c], var)
    total = reward.current_error(bt, stats.prec, stats.hy, gamma)
    return total + reward.fixed_sum(jnp.where(valid, d, 0.0))


__all__ = [
    "BUILTIN",
    "AddReading",
    "AgentCandidates",
    "AgentPace",
    "AgentRead",
    "BeliefModel",
    "CellStats",
    "Distances",
    "Draw",
    "EmptySums",
    "ExpectedError",
    "Fixed",
    "Gather",
    "Hints",
    "History",
    "Information",
    "Mean",
    "Measure",
    "OnTable",
    "PointActions",
    "Pooled",
    "Posterior",
    "Render",
    "RowStats",
    "Sensor",
    "SensorError",
    "TempFloats",
    "candidate_error",
    "check_sensor",
    "gather_sum",
    "load",
    "require",
    "scatter",
    "table_distances",
    "view_sum",
]
