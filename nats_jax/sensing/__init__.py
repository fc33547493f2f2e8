"""Sensors: what differs between sensing models, as values the event loop is handed.

A sensor module exposes `make(spec, grid, visibility=None) -> Sensor`, like a policy
module: the built-ins are `nats_jax.sensing.pyramid` (model §2) and
`nats_jax.sensing.region` (model §11); any importable module with the same `make` is
a user's sensor (`sensing=<dotted.module>`, see `load`). The event loop
(`nats_jax.simulate`), the runner and the program cache ask the sensor and never
compare its name.

A `Sensor` is the world side: its action table, how the world answers an action
(`measure`), the distances travel needs, and hints for the runner (`Hints`). Its
`BeliefModel` is the inference side: the sufficient statistics a belief keeps of the
readings (how one measurement adds to the running sums, how the statistics of a set
of measurements are gathered from the history), the SBL posterior of those
statistics, its Thompson draw, model §4 / 11's expected error of every action and
IG's information of every action. Policies are built on a sensor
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
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nats_jax.checks import module_make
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


class Hints(NamedTuple):
    """What the runner, the program cache and the tables need to know of a sensor
    (instead of its name). The defaults suit a cheap sensor with running sums."""

    trial_chunk: int | None = None  # run cells one at a time in chunks of this many
    #                                 trials per device (fewer: all of them; None: any batch)
    row_buckets: bool = False  # steps read only the history rows that can be filled by
    #                            then (Simulator.segments); a trial runs as one chunk
    temp_floats: Callable | None = None  # spec -> extra per-trial temporaries, in floats
    band_scale: bool = True  # readings follow the world's band variances (model §2); False:
    #                          the cell's band_scale does not apply and tables show none


class BeliefModel(NamedTuple):
    """The inference side of a sensor: statistics, posterior, draw, expected error.

    `stats` names the statistics' family ("cells": CellStats, "rows": RowStats). A
    model with running sums (`running`) keeps them per agent and pooled in the loop's
    state; one without gathers its statistics from the history (which the loop then
    keeps). var (B,) below is the band variances the belief assumes (a policy's
    `belief_var`: the sensor's, or nats_flat's band-0 for all)."""

    stats: str  # "cells" | "rows": the family of statistics
    running: bool  # statistics are running sums (add, pooled) rather than history reads
    empty: Callable  # (dtype) -> the running sums before any reading (() when none)
    add: Callable  # (cells (Q,), w (Q,), wy (Q,)) -> what one reading adds to the sums
    pooled: Callable  # (sums, History, n_rows, n_done=None) -> stats of the first n_done
    #                   readings (None: all completed; `sums` are theirs)
    gather: Callable  # (History, seen bool (T,), n_rows) -> stats of the readings seen
    posterior: Callable  # (*stats, params) -> posterior pytree (SBL, model §3)
    mean: Callable  # posterior -> (M,) posterior mean
    draw: Callable  # (key, posterior, stats) -> (M,) Thompson sample (not binarized)
    expected_error: Callable  # (beta_t, posterior, stats, var) -> (A,) L(a), model §4 / 11
    information: Callable  # (posterior, stats, var) -> (A,) IG of each action (model §5)


class Sensor(NamedTuple):
    """A sensing model: actions, how the world answers one, and its belief model.

    `measure(key, beta, action, params)` returns the reading of one action:
    (slot (Q,) int32, band (Q,) int32, valid (Q,) bool, y (Q,)); the slot is what the
    reading's statistics are added under (`BeliefModel.add`: the cell for one-hot
    readings, M for an invalid slot). A reading of band b enters the statistics with
    weight 1 / var[b], var a policy's `belief_var(params)`.
    """

    name: str  # the module that made it (for messages; the loop never tests it)
    grid: Grid
    table: ActionTable  # the candidate actions: cells, bands, validity, where the agent stands
    slots: int  # Q: history slots of one reading
    measure: Callable  # see above
    belief_var: Callable  # params -> (B,) the variances a belief assumes by default
    distances: Callable  # pos -> (A,) metres from cell pos to each action's cell
    model: BeliefModel
    hints: Hints = Hints()
    point: Callable | None = None  # () -> (Sensor, (M,) int32 the action that reads cell m
    #                                alone at band 0): point sensing; None: no such actions
    render: Callable | None = None  # (action) -> bool (M,) the cells an action senses
    on_table: Callable | None = None  # (ActionTable) -> Sensor: the same model over another
    #                                   table of one-hot views (a policy's own table)
    team: Any = None  # a team's per-agent readings (`nats_jax.sensing.team.Team`, model
    #                   §13): the loop and the policies then read by agent and position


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
    return sensor


def require(sensor: Sensor, needs: str | None, what: str):
    """The one check of a policy's (or estimate's) declared statistics family against
    the sensor's: SensorError in one line on a mismatch."""
    if needs is not None and needs != sensor.model.stats:
        raise SensorError(
            f"{what} needs per-{needs[:-1]} statistics ({needs!r}); sensor "
            f"{sensor.name!r} keeps {sensor.model.stats!r} statistics"
        )


def options(spec) -> dict:
    """The sensor's own keys (`sensing.<key>` other than kind) as a dict."""
    return dict(spec.sensor_options)


def scatter(M, cells, vals):
    """Sum vals into M cells; index M (invalid slot) is dropped. The cells of one view
    are distinct, so for one view no two values meet and the result is exact."""
    return jnp.zeros(M + 1, vals.dtype).at[cells.reshape(-1)].add(vals.reshape(-1))[:M]


__all__ = [
    "BUILTIN",
    "BeliefModel",
    "CellStats",
    "Hints",
    "History",
    "RowStats",
    "Sensor",
    "SensorError",
    "load",
    "require",
    "scatter",
]
