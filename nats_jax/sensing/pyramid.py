"""Pyramid field-of-view sensing (model §2): 12 one-hot readings per action.

An action stands at a cell and looks in one of 4 directions; each valid slot reads
one cell with the depth band's noise (one-sided clipped or Gaussian, `spec.one_sided`).
Readings are one-hot rows, so the belief keeps per-cell sums (`CellStats`, model §3's
diagonal form): the posterior is `sbl.posterior_diag`, the draw mu + sqrt(V) z, the
expected error model §4's (M, bands) table summed over each view by the stencil of
`reward.make_view_sum`, IG's information sum_q 0.5 log(1 + V_cq / s_q) alike.

`one_hot` builds such a sensor over any table of one-hot views (the point policy's
single-cell actions, a user's disc of cells: examples/disc_sensor.py); views that are
not the pyramid stencil are summed by a gather over their slots instead.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from nats_jax import reward, sbl
from nats_jax.sensing import (  # noqa: F401 - gather_sum, view_sum: their names here too
    BeliefModel,
    CellStats,
    Distances,
    Hints,
    History,
    Sensor,
    gather_sum,
    scatter,
    table_distances,
    view_sum,
)
from nats_jax.types import BeliefVar
from nats_jax.world import (
    N_BANDS,
    ActionTable,
    Grid,
    fov_table,
    noise_one_sided,
    observe,
    point_table,
)

DEFAULT_HINTS = Hints()


def cell_distances(grid: Grid):
    """f(pos) -> (A,) metres from cell `pos` to each pyramid action's cell (a // 4), as
    elementwise work on the M cells (no gather over the A actions)."""
    x, y = (jnp.asarray(grid.xy[:, i]) for i in (0, 1))

    def dist(pos):
        d = jnp.sqrt((x - x[pos]) ** 2 + (y - y[pos]) ** 2)
        return jnp.broadcast_to(d[:, None], (grid.M, 4)).reshape(-1)

    return dist


def cells_model(
    grid: Grid, table: ActionTable, n_bands: int, em_iters: int, dense: bool = False
) -> BeliefModel:
    """The belief model of one-hot readings: per-cell sums, SBL (model §3-5).

    dense: the dense SBL forms of model §11's machinery on the one-hot rows,
    P = diag(prec): the (M, M) Cholesky E-step (`sbl.posterior_dense`, posterior
    (mu, cov, gamma)), the draw mu + L^-T z (`sbl.thompson_dense`) and the reward by
    Woodbury over each action's rows (`reward.expected_mse_dense`). The same posterior,
    draw and reward as the diagonal forms in exact arithmetic, at O(M^3) per EM sweep: a
    check of the dense path through the whole simulator (tests/test_dense.py), not a
    setting."""
    M = grid.M
    cells_of = jnp.asarray(table.cells)
    sum_views = view_sum(grid, table, n_bands)

    def empty(dtype):
        return CellStats(jnp.zeros(M, dtype), jnp.zeros(M, dtype))

    def add(cells, w, wy):
        return CellStats(scatter(M, cells, w), scatter(M, cells, wy))

    def pooled(sums, hist: History, n_rows, n_done=None):
        return sums

    def gather(hist: History, seen, n_rows):
        cells, seen = cells_of[hist.action], seen[:, None]
        return CellStats(
            scatter(M, cells, jnp.where(seen, hist.w, 0.0)),
            scatter(M, cells, jnp.where(seen, hist.wy, 0.0)),
        )

    def mean(post):
        return post[0]

    def information(post, stats, var):
        return sum_views(0.5 * jnp.log1p(post[1][:, None] / var[None, :]))

    if not dense:

        def posterior(prec, hy, params):
            return sbl.posterior_diag(
                prec, hy, a=params.a, b=params.b, gamma0=params.gamma0, em_iters=em_iters
            )

        def draw(key, post, stats):
            return sbl.thompson_diag(key, post[0], post[1])

        def expected_error(bt, post, stats: CellStats, var):
            gamma = post[2]
            tab = reward.delta_table(bt, stats.prec, stats.hy, gamma, var)
            return reward.current_error(bt, stats.prec, stats.hy, gamma) + sum_views(tab)

        def fixed(post, stats: CellStats):
            # model §3's E-step with gamma held: V = 1 / (1/gamma + prec), mu = V hy
            gamma = post[2]
            var = 1.0 / (1.0 / gamma + stats.prec)
            return var * stats.hy, var, gamma

    else:
        ok = np.asarray(table.valid)
        X = np.zeros(table.cells.shape + (M + 1,), np.float32)
        np.put_along_axis(X, np.asarray(table.cells)[..., None], 1.0, axis=-1)
        X = jnp.asarray(X[..., :M] * ok[..., None])  # (A, Q, M), 0 rows if invalid
        band = jnp.asarray(table.band)

        def posterior(prec, hy, params):
            return sbl.posterior_dense(
                jnp.diag(prec), hy, a=params.a, b=params.b, gamma0=params.gamma0,
                em_iters=em_iters,
            )  # fmt: skip

        def draw(key, post, stats):
            return sbl.thompson_dense(key, post[0], jnp.diag(stats.prec), post[2])

        def expected_error(bt, post, stats, var):
            mu, cov, _ = post
            return reward.expected_mse_dense(bt, mu, cov, X.astype(mu.dtype), var[band])

        def information(post, stats, var):
            return sum_views(0.5 * jnp.log1p(jnp.diag(post[1])[:, None] / var[None, :]))

        fixed = None  # the dense path is a check of the simulator, not a setting

    return BeliefModel(
        stats="cells",
        running=True,
        empty=empty,
        add=add,
        pooled=pooled,
        gather=gather,
        posterior=posterior,
        mean=mean,
        draw=draw,
        expected_error=expected_error,
        information=information,
        fixed=fixed,
    )


def one_hot(
    name: str,
    grid: Grid,
    table: ActionTable,
    *,
    world_var: BeliefVar,
    belief_var: BeliefVar,
    em_iters: int,
    one_sided: bool,
    distances: Distances | None = None,
    n_bands: int = N_BANDS,
    dense: bool = False,
    hints: Hints = DEFAULT_HINTS,
) -> Sensor:
    """A sensor of one-hot views over `table`: a valid slot q of an action reads its
    cell with noise variance world_var(params)[band_q] (`world.observe`: one-sided
    clipped, or Gaussian); the belief assumes belief_var(params)[band] (B,).
    distances: pos -> (A,) metres (default: a gather over the table's cells)."""
    cells, band, valid = (jnp.asarray(x) for x in (table.cells, table.band, table.valid))

    def measure(key, beta, a, params, one_sided_=one_sided):
        c, ok, b = cells[a], valid[a], band[a]
        one = noise_one_sided(one_sided_, params)  # spec's, or the cell's (traced)
        y = observe(key, beta, c, ok, world_var(params)[b], params.mu_s, one_sided=one)
        return c, b, ok, y

    def render(a):
        return scatter(grid.M, cells[a], valid[a].astype(jnp.float32)) > 0

    def rebuild(other: ActionTable) -> Sensor:
        return one_hot(
            name, grid, other, world_var=world_var, belief_var=belief_var,
            em_iters=em_iters, one_sided=one_sided, n_bands=n_bands, dense=dense,
            hints=hints,
        )  # fmt: skip

    def point():
        return rebuild(point_table(grid)), jnp.arange(grid.M, dtype=jnp.int32)

    return Sensor(
        name=name,
        grid=grid,
        table=table,
        slots=table.cells.shape[1],
        measure=measure,
        belief_var=belief_var,
        distances=distances or table_distances(grid, table),
        model=cells_model(grid, table, n_bands, em_iters, dense),
        hints=hints,
        point=point,
        render=render,
        on_table=rebuild,
    )


def band_var(params):
    """(B,) model §2's band variances sigma2 * band_scale."""
    return params.band_var


def make(spec, grid: Grid, visibility=None, *, dense: bool = False) -> Sensor:
    """The pyramid sensor of model §2 on `grid` (occlusion: `visibility`)."""
    table = fov_table(grid, visibility)
    return one_hot(
        "pyramid",
        grid,
        table,
        world_var=band_var,
        belief_var=band_var,
        em_iters=spec.em_iters,
        one_sided=spec.one_sided,
        distances=cell_distances(grid),
        dense=dense,
    )
