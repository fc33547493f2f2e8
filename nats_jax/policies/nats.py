"""NATS: Noise-Aware Thompson Sampling (DESIGN 3-4).

Each decision: SBL posterior of the agent's visible data, one Thompson sample
(binarized by default), the exact expected posterior error of every field-of-view
action from an (M, bands) table and one stencil sum, plus the optional travel term.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import reward, sbl
from nats_jax.types import Params, Policy, Spec, View, policy
from nats_jax.world import N_BANDS, ActionTable, Grid, fov_table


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


class Parts(NamedTuple):
    """NATS's pieces over the pyramid actions; `make` chooses by `reward.choose_travel`
    on `expected`'s L."""

    table: ActionTable
    belief: Callable  # (prec, hy, params) -> posterior
    expected: Callable  # (key, view, posterior, params) -> L (A,), DESIGN 4
    belief_var: Callable  # params -> (B,) the belief's band variances
    dist_from: Callable  # pos -> (A,) metres
    valid: jax.Array  # bool (A,)


def parts(
    spec: Spec, grid: Grid, visibility=None, *, flat_noise: bool = False, dense: bool = False
) -> Parts:
    """flat_noise: the belief assumes every band has band-0 variance (`nats_flat`), while
    the world keeps its depth-aware noise.

    dense: the dense SBL forms of DESIGN 11's machinery on the pyramid's one-hot rows,
    P = diag(prec): the (M, M) Cholesky E-step (`sbl.posterior_dense`, posterior
    (mu, cov, gamma)), the draw mu + L^-T z (`sbl.thompson_dense`) and the reward by
    Woodbury over each action's rows (`reward.expected_mse_dense`). The same posterior,
    draw and reward as the diagonal forms in exact arithmetic, at O(M^3) per EM sweep: a
    check of the dense path through the whole simulator (tests/test_dense.py), not a
    setting.
    """
    table = fov_table(grid, visibility)
    valid = jnp.asarray(table.any_valid)

    def belief_var(params: Params):
        bv = params.band_var
        return jnp.full_like(bv, bv[0]) if flat_noise else bv

    if dense:
        cells, ok = np.asarray(table.cells), np.asarray(table.valid)
        X = np.zeros(cells.shape + (grid.M + 1,), np.float32)
        np.put_along_axis(X, cells[..., None], 1.0, axis=-1)
        X = jnp.asarray(X[..., : grid.M] * ok[..., None])  # (A, Q, M), 0 rows if invalid
        band = jnp.asarray(table.band)

        def belief(prec, hy, params: Params):
            P = jnp.diag(prec)
            return sbl.posterior_dense(
                P, hy, a=params.a, b=params.b, gamma0=params.gamma0, em_iters=spec.em_iters
            )

        def expected(key, view: View, post, params: Params):
            mu, cov, gamma = post
            bt = sbl.thompson_dense(key, mu, jnp.diag(view.prec), gamma)
            if spec.binarize:
                bt = sbl.binarize(bt, params.mu_s)
            return reward.expected_mse_dense(
                bt, mu, cov, X.astype(mu.dtype), belief_var(params)[band]
            )

    else:
        view_sum = reward.make_view_sum(table, grid, N_BANDS)
        belief = sbl_belief(spec)

        def expected(key, view: View, post, params: Params):
            mu, var, gamma = post
            bt = sbl.thompson_diag(key, mu, var)
            if spec.binarize:
                bt = sbl.binarize(bt, params.mu_s)
            tab = reward.delta_table(bt, view.prec, view.hy, gamma, belief_var(params))
            return reward.current_error(bt, view.prec, view.hy, gamma) + view_sum(tab)

    return Parts(table, belief, expected, belief_var, cell_distances(grid), valid)


def make(spec: Spec, grid: Grid, visibility=None, *, flat_noise: bool = False) -> Policy:
    """NATS over the pyramid field-of-view actions (`parts`; flat_noise: `nats_flat`)."""
    if spec.sensing == "region":
        from nats_jax import region

        return region.make_policy(spec, grid, "nats")
    p = parts(spec, grid, visibility, flat_noise=flat_noise)

    def decide(key, view: View, post, params: Params):
        L = p.expected(key, view, post, params)
        return reward.choose_travel(
            L, lambda: p.dist_from(view.pos), p.valid, params.alpha, params.radius
        )

    return policy(p.table, p.belief, decide, sbl_estimate, p.belief_var)
