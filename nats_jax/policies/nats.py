"""NATS: Noise-Aware Thompson Sampling (DESIGN 3-4).

Each decision: SBL posterior of the agent's visible data, one Thompson sample
(binarized by default), the exact expected posterior error of every field-of-view
action from an (M, bands) table and one gather-sum, plus the optional travel term.
"""

from __future__ import annotations

import jax.numpy as jnp
from nats_jax import reward, sbl
from nats_jax.types import Params, Policy, Spec, View
from nats_jax.world import Grid, N_BANDS, fov_table


def sbl_estimate(spec: Spec, belief_var):
    """Estimate of DESIGN 8: support of the SBL posterior mean of pooled data."""

    def estimate(prec, hy, params: Params):
        mu, _, _ = sbl.posterior_diag(prec, hy, a=params.a, b=params.b, gamma0=params.gamma0,
                                      em_iters=spec.em_iters)
        return sbl.support_estimate(mu)

    return estimate


def make(spec: Spec, grid: Grid, visibility=None, *, flat_noise: bool = False) -> Policy:
    """NATS over the pyramid field-of-view actions.

    flat_noise: the belief assumes every band has band-0 variance (`nats_flat`), while
    the world keeps its depth-aware noise.
    """
    table = fov_table(grid, visibility)
    view_sum = reward.make_view_sum(table, grid.M, N_BANDS)
    act_xy = jnp.asarray(grid.xy[table.pos])
    cell_xy = jnp.asarray(grid.xy)
    valid = jnp.asarray(table.any_valid)

    def belief_var(params: Params):
        bv = params.band_var
        return jnp.full_like(bv, bv[0]) if flat_noise else bv

    def decide(key, view: View, params: Params):
        mu, var, gamma = sbl.posterior_diag(view.prec, view.hy, a=params.a, b=params.b,
                                            gamma0=params.gamma0, em_iters=spec.em_iters)
        bt = sbl.thompson_diag(key, mu, var)
        if spec.binarize:
            bt = sbl.binarize(bt, params.mu_s)
        tab = reward.delta_table(bt, view.prec, view.hy, gamma, belief_var(params))
        cur = reward.current_error(bt, view.prec, view.hy, gamma)
        L = cur + view_sum(tab)
        dist = jnp.linalg.norm(act_xy - cell_xy[view.pos], axis=-1)
        return reward.choose(L, dist, valid, params.alpha, params.radius).astype(jnp.int32)

    return Policy(table=table, decide=decide, estimate=sbl_estimate(spec, belief_var),
                  belief_var=belief_var)
