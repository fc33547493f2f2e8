"""One trial replayed for pictures (`nats_jax.render`): its records, history and the
pooled posterior after every measurement."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import sbl
from nats_jax.simulate import Record, make, scatter, trial_keys
from nats_jax.types import Params, Spec


class Trace(NamedTuple):
    """One trial replayed for pictures: per measurement t (completion order)."""

    records: Record  # numpy leaves (T, ...)
    beta: np.ndarray  # (M,) true signal
    cells: np.ndarray  # int (T, Q) sensed cells (M: invalid slot)
    pos: np.ndarray  # int (T,) cell the agent stood on
    mu: np.ndarray  # (T, M) posterior mean of the pooled data after t
    est: np.ndarray  # bool (T, M) the scored support after t (Env.estimate)


def trace_trial(spec: Spec, params: Params, seed: int, trial: int = 0) -> Trace:
    """Re-runs trial `trial` of a cell (same key, so the same episode as in the batch)
    and rebuilds the pooled posterior after every measurement from its history."""
    env = make(spec, params, keep_history=True)
    key = trial_keys(seed, 1, start=trial)[0]

    def run(key):
        s, rec = env.rollout(key, params)
        M = spec.M
        dprec = jax.vmap(lambda c, v: scatter(M, c, v))(s.cells, s.w)
        dhy = jax.vmap(lambda c, v: scatter(M, c, v))(s.cells, s.wy)
        prec, hy = jnp.cumsum(dprec, axis=0), jnp.cumsum(dhy, axis=0)
        if s.wc.shape[0]:  # the clip evidence is in the history (llr, or a belief reads it)
            clip = jnp.cumsum(jax.vmap(lambda c, v: scatter(M, c, v))(s.cells, s.wc), axis=0)
        else:
            clip = jnp.zeros((spec.T, 0), hy.dtype)
        mu = jax.vmap(
            lambda p, h: sbl.posterior_diag(
                p, h, a=params.a, b=params.b, gamma0=params.gamma0, em_iters=spec.em_iters
            )[0]
        )(prec, hy)
        est = jax.vmap(lambda p, h, c: env.estimate(p, h, c, params))(prec, hy, clip)
        return rec, s.beta, s.cells, mu, est

    rec, beta, cells, mu, est = jax.tree.map(np.asarray, jax.jit(run)(key))
    pos = np.asarray(env.policy.table.pos)[np.maximum(rec.action, 0)]
    return Trace(rec, beta, cells, pos, mu, est)
