"""NATS: Noise-Aware Thompson Sampling (model §3-4, and model §11 for dense rows).

Each decision: the SBL posterior of the agent's visible data, one Thompson sample
(binarized by default), the exact expected posterior error of every action, plus the
optional travel term. One decision path for every sensor: the posterior, the draw
and the expected error are the sensor's (`nats_jax.sensing.BeliefModel`): for the
pyramid an (M, bands) table and one stencil sum, for region sensing model §11's
one-row reward from the dense posterior's factors.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from nats_jax import reward, sbl
from nats_jax.sensing import Sensor
from nats_jax.types import Params, Policy, Spec, View, policy
from nats_jax.world import ActionTable


def sbl_belief(spec: Spec):
    """belief(prec, hy, params) -> (mu, var, gamma): the SBL posterior (model §3) of
    per-cell sums (for a policy that builds its own table of one-hot views)."""

    def belief(prec, hy, params: Params):
        return sbl.posterior_diag(
            prec, hy, a=params.a, b=params.b, gamma0=params.gamma0, em_iters=spec.em_iters
        )

    return belief


def sbl_estimate(post, params: Params):
    """Estimate of model §8: support of the SBL posterior mean (of pooled data)."""
    return sbl.support_estimate(post[0])


class Parts(NamedTuple):
    """NATS's pieces over a sensor's actions; `make` chooses by `reward.choose_travel`
    on `expected`'s L."""

    table: ActionTable
    belief: Callable  # (*stats, params) -> posterior
    expected: Callable  # (key, view, posterior, params) -> L (A,), model §4 / 11
    #                     = error(sample(key, view, posterior, params), ...)
    belief_var: Callable  # params -> (B,) the belief's band variances
    dist_from: Callable  # (agent, pos, params) -> (A,) metres (`Sensor.travel`)
    sensor: Sensor
    valid_of: Callable  # (view, params) -> bool (A,): the deciding agent's valid actions
    sample: Callable  # (key, view, posterior, params) -> beta_t, model §3's Thompson sample
    error: Callable  # (beta_t, posterior, stats, view, params) -> L (A,) of the view's
    #                  agent at its position, for the statistics `stats`


def parts(spec: Spec, sensor: Sensor, *, flat_noise: bool = False) -> Parts:
    """flat_noise: the belief assumes every band has band-0 variance (`nats_flat`), while
    the world keeps its depth-aware noise."""
    model = sensor.model

    def belief_var(params: Params):
        bv = sensor.belief_var(params)
        return jnp.full_like(bv, bv[0]) if flat_noise else bv

    def sample(key, view: View, post, params: Params):
        bt = model.draw(key, post, view.stats)
        return sbl.binarize(bt, params.mu_s) if spec.binarize else bt

    def error(bt, post, stats, view: View, params: Params):
        var = belief_var(params)
        return sensor.expected_error(bt, post, stats, var, view.agent, view.pos, params)

    def expected(key, view: View, post, params: Params):
        return error(sample(key, view, post, params), post, view.stats, view, params)

    def dist_from(agent, pos, params: Params):
        return sensor.travel(agent, pos, None, params)[0]

    def valid_of(view: View, params: Params):
        return sensor.valid_actions(view.agent, view.pos, params)

    return Parts(
        sensor.table, model.posterior, expected, belief_var, dist_from, sensor, valid_of,
        sample, error,
    )  # fmt: skip


def _diag_var(post, mu):
    """(M,) posterior variances V_cc of a sensor's posterior: a `var` field (dense
    rows), else its second entry, (M,) (diagonal SBL) or the covariance (M, M)."""
    v = post.var if hasattr(post, "var") else post[1]
    return jnp.diagonal(v, axis1=-2, axis2=-1) if v.ndim == mu.ndim + 1 else v


def risk_of(spec: Spec, sensor: Sensor):
    """f(post, stats, params) -> (A,) STAR's risk of each action's position (model §13):
    risk(p) = q_p + sum_c v(c, p) q_c, q the threat levels of the posterior
    (`reward.threat_level`; a cell is read where its statistics hold a reading, every
    cell for statistics without per-cell sums), v the terrain's visibility fraction
    (open ground: v = 1), summed in a fixed order (`reward.fixed_sum`)."""
    pos = jnp.asarray(sensor.table.pos)
    frac = None
    if spec.terrain is not None:
        from nats_jax.terrain import fraction_for_spec

        frac = jnp.asarray(fraction_for_spec(spec.terrain).T)  # [p, c] = v(c, p)

    def risk(post, stats, params: Params):
        mu = sensor.model.mean(post)
        prec = getattr(stats, "prec", None)
        read = prec > 0 if prec is not None else jnp.ones(mu.shape, bool)
        q = reward.threat_level(mu, _diag_var(post, mu), read, params.threat_prior)
        seen = reward.fixed_sum(q[None, :] * frac) if frac is not None else reward.fixed_sum(q)
        return (q + seen)[pos]

    return risk


def make(spec: Spec, sensor: Sensor, *, flat_noise: bool = False, star: bool = False) -> Policy:
    """NATS over the sensor's actions (`parts`; flat_noise: `nats_flat`). With
    `reward.risk` > 0 the score has STAR's risk term (model §13); star: STAR, the risk
    term always, with weight reward.risk or 1 where it is 0."""
    p = parts(spec, sensor, flat_noise=flat_noise)
    mean = sensor.model.mean
    risk = risk_of(spec, sensor)

    def decide(key, view: View, post, params: Params):
        L = p.expected(key, view, post, params)
        valid = p.valid_of(view, params)

        def plain():
            return reward.choose_travel(
                L, lambda: p.dist_from(view.agent, view.pos, params), valid, params.alpha,
                params.radius, spec.normalize,
            )  # fmt: skip

        def risky():
            w_v = jnp.where(params.risk > 0, params.risk, 1.0) if star else params.risk
            r = risk(post, view.stats, params)
            return reward.choose_risk(
                L, p.dist_from(view.agent, view.pos, params), r, valid, params.alpha,
                params.radius, w_v, spec.normalize,
            )  # fmt: skip

        if star:
            return risky()
        return jax.lax.cond(params.risk == 0, plain, risky)

    def estimate(post, params: Params):
        return sbl.support_estimate(mean(post))

    return policy(
        p.table, p.belief, decide, estimate, p.belief_var, sensor=sensor,
        label="NATS", color="tab:blue",  # nats_flat and star show as themselves
        teams=True,
    )  # fmt: skip
