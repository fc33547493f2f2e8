"""NATS-track: nats_exact's belief with model §16's prediction of moving targets.

The belief is nats_exact's (`nats_jax.policies.nats_exact`): per cell the posterior
log-odds lo_m = logit(rho) + E_m of a target, E_m the exact log-likelihood ratio of the
cell's readings and rho the target fraction learned by EM. Between two events dt apart
the simulator calls `predict` on the statistics (pooled and each agent's): the cells'
probabilities p = sigmoid(lo) are pushed through the walk's kernel,
p <- sum_n Pois(n; rate dt) W^n p with the world's cap (`nats_jax.motion.predict`,
rate = world.move_rate), and the predicted evidence E'_m = logit(p'_m) - logit(rho) is
written back into the statistics (hy <- (E' - clip + mu_s^2 / 2 prec) / mu_s, prec and
clip kept), so that the exact likelihood update of the next readings adds to it and the
decision, nats_exact's, reads the belief predicted to the decision time (an async
decision is taken at the completion time the statistics were predicted to). p' is
kept in [1e-6, 1 - 1e-6] (the log-odds finite).

Approximations. The kernel is a lone target's (the cells' marginals move as if each
target walked alone: with k targets the no-collision rule couples them, a blocked step
stays; the error is of order the chance that two targets are neighbours). rho is
learned again from the predicted evidence of the read cells (cells never read, prec = 0,
count as unread for rho even where predicted mass reached them). With rate dt = 0 the
statistics are returned unchanged, so with world.move_rate = 0 the policy is nats_exact
bit for bit.
"""

from __future__ import annotations

import jax.numpy as jnp

from nats_jax import motion
from nats_jax.policies import nats_exact
from nats_jax.sensing import CellStats, Sensor
from nats_jax.types import Params, Policy, Spec

P_MIN = 1e-6  # predicted probabilities stay in [P_MIN, 1 - P_MIN]


def make_predict(n1: int, n2: int, cap: int):
    """predict(stats, clip, dt, params) -> (stats, clip) of the module docstring."""

    def predict(stats, clip, dt, params: Params):
        prec, hy = stats
        mu = params.mu_s
        E = nats_exact.evidence(prec, hy, clip, mu)
        rho = nats_exact.learn_rho(E, prec > 0)
        lrho = jnp.log(rho) - jnp.log1p(-rho)
        mean = params.move_rate * dt
        p = 1.0 / (1.0 + jnp.exp(-(lrho + E)))
        q = jnp.clip(motion.predict(p, n1, n2, mean, cap), P_MIN, 1.0 - P_MIN)
        E2 = jnp.log(q) - jnp.log1p(-q) - lrho
        c = 0.0 if clip is None else clip
        hy2 = (E2 - c + 0.5 * mu**2 * prec) / mu
        return CellStats(prec, jnp.where(mean > 0, hy2, hy).astype(hy.dtype)), clip

    return predict


def make(spec: Spec, sensor: Sensor) -> Policy:
    """nats_exact's policy with `predict` (module docstring)."""
    base = nats_exact.make(spec, sensor)
    return base._replace(
        predict=make_predict(spec.n1, spec.n2, spec.max_steps),
        label="NATS-track",
        color="darkgoldenrod",
    )
