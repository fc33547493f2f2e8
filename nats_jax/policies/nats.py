"""NATS: Noise-Aware Thompson Sampling (DESIGN 3-4).

Each decision: SBL posterior of the agent's visible data, one Thompson sample
(binarized by default), the exact expected posterior error of every field-of-view
action from an (M, bands) table and one stencil sum, plus the optional travel term.
"""

from __future__ import annotations

import jax.numpy as jnp

from nats_jax import reward, sbl
from nats_jax.types import Params, Policy, Spec, View, policy
from nats_jax.world import N_BANDS, Grid, fov_table


def sbl_belief(spec: Spec):
    """belief(prec, hy, params) -> (mu, var, gamma): the SBL posterior (DESIGN 3)."""

    def belief(prec, hy, params: Params):
        return sbl.posterior_diag(
            prec, hy, a=params.a, b=params.b, gamma0=params.gamma0, em_iters=spec.em_iters
        )

    return belief


def sbl_estimate(post, params: Params):
    """Estimate of DESIGN 8: support of the SBL posterior mean (of pooled data)."""
    return sbl.support_estimate(post[0])


def cell_distances(grid: Grid):
    """f(pos) -> (A,) metres from cell `pos` to each pyramid action's cell (a // 4), as
    elementwise work on the M cells (no gather over the A actions)."""
    x, y = (jnp.asarray(grid.xy[:, i]) for i in (0, 1))

    def dist(pos):
        d = jnp.sqrt((x - x[pos]) ** 2 + (y - y[pos]) ** 2)
        return jnp.broadcast_to(d[:, None], (grid.M, 4)).reshape(-1)

    return dist


def make(spec: Spec, grid: Grid, visibility=None, *, flat_noise: bool = False) -> Policy:
    """NATS over the pyramid field-of-view actions.

    flat_noise: the belief assumes every band has band-0 variance (`nats_flat`), while
    the world keeps its depth-aware noise.
    """
    if spec.sensing == "region":
        from nats_jax import region

        return region.make_policy(spec, grid, "nats")
    table = fov_table(grid, visibility)
    view_sum = reward.make_view_sum(table, grid, N_BANDS)
    dist_from = cell_distances(grid)
    valid = jnp.asarray(table.any_valid)

    def belief_var(params: Params):
        bv = params.band_var
        return jnp.full_like(bv, bv[0]) if flat_noise else bv

    def decide(key, view: View, post, params: Params):
        mu, var, gamma = post
        bt = sbl.thompson_diag(key, mu, var)
        if spec.binarize:
            bt = sbl.binarize(bt, params.mu_s)
        tab = reward.delta_table(bt, view.prec, view.hy, gamma, belief_var(params))
        L = reward.current_error(bt, view.prec, view.hy, gamma) + view_sum(tab)
        return reward.choose_travel(
            L, lambda: dist_from(view.pos), valid, params.alpha, params.radius
        )

    return policy(table, sbl_belief(spec), decide, sbl_estimate, belief_var)
