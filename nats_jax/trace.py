"""One trial replayed for pictures (`nats_jax.render`): its records, history and the
pooled posterior after every measurement, from the sensor's statistics (any sensor)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax.sensing import scatter
from nats_jax.simulate import Record, make, trial_keys
from nats_jax.types import Params, Spec


class Trace(NamedTuple):
    """One trial replayed for pictures: per measurement t (completion order)."""

    records: Record  # numpy leaves (T, ...)
    beta: np.ndarray  # (M,) true signal
    cells: np.ndarray  # int (T, Q) cells measurement t sensed (`Sensor.render`; M: none)
    pos: np.ndarray  # int (T,) cell the agent stood on
    mu: np.ndarray  # (T, M) posterior mean of the pooled data after t
    est: np.ndarray  # bool (T, M) the scored support after t (Env.estimate)
    truth: np.ndarray | None = None  # bool (T, M) the targets' cells after t (moving
    #                                  targets, model §16; None: beta's, still)


def trace_trial(spec: Spec, params: Params, seed: int, trial: int = 0) -> Trace:
    """Re-runs trial `trial` of a cell (same key, so the same episode as in the batch)
    and rebuilds the pooled posterior after every measurement from its history (the
    sensor's `gather` of the first t + 1 measurements; `mean` of the SBL posterior)."""
    env = make(spec, params, keep_history=True)
    key = trial_keys(seed, 1, start=trial)[0]

    sensor, model = env.sensor, env.sensor.model
    T, M = spec.T, spec.M

    def run(key):
        s, rec = env.rollout(key, params)
        hist = s.history
        # The statistics of the first t + 1 measurements, for every t (the sensor's own).
        stats = jax.vmap(lambda t: model.gather(hist, jnp.arange(T) <= t, T))(jnp.arange(T))
        if jax.tree.leaves(s.log.clip):  # clip evidence in the log (llr, or a belief that reads it)
            cells = jnp.asarray(sensor.table.cells)[s.log.measured]
            clip = jnp.cumsum(jax.vmap(lambda c, v: scatter(M, c, v))(cells, s.log.clip), axis=0)
        else:
            clip = jnp.zeros((T, 0), s.log.w.dtype)
        mu = jax.vmap(lambda x: model.mean(model.posterior(*x, params)))(stats)
        est = jax.vmap(lambda x, c: env.estimate(x, c, params))(stats, clip)
        sensed = jax.vmap(sensor.render)(jnp.maximum(rec.action, 0))
        return rec, s.beta, sensed, mu, est

    rec, beta, sensed, mu, est = jax.tree.map(np.asarray, jax.jit(run)(key))
    pos = np.asarray(sensor.table.pos)[np.maximum(rec.action, 0)]
    Q = max(1, int(sensed.sum(axis=1).max()))
    cells = np.full((T, Q), M, np.int64)
    for t, row in enumerate(sensed):
        c = np.flatnonzero(row)
        cells[t, : c.size] = c
    truth = None
    if rec.truth is not None:  # model §16: the recorded supports (aged or predicted
        #                       statistics are not the history's, so est is the record's)
        truth = np.unpackbits(rec.truth, axis=-1)[:, :M].astype(bool)
        est = np.unpackbits(rec.est if rec.est.ndim == 2 else rec.est[:, 0], axis=-1)[:, :M]
        est = est.astype(bool)
    return Trace(rec, beta, cells, pos, mu, est, truth)
