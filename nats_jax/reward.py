"""NATS design stage: exact expected posterior error of every candidate action (model §4).

For action a with valid slots (c_q, s_q), Gamma fixed and y ~ N(X_a beta_t, S_a):
    L(a) = ||beta_t - E mu'||^2 + trace(Cov mu').
With one-hot rows L decomposes per cell, so a decision costs O(M * bands) for a table
plus one field-of-view stencil sum, O(M * Q) (`make_view_sum`, model §12).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_factor, cho_solve

from nats_jax.world import ActionTable, Grid, Q, fov_offsets, fov_table


def _delta(bt, hy, P, s):
    """Change of the per-cell expected squared error when cell (bt, hy, P) gets one
    reading of variance s: (bt - (hy + bt/s)/(P + 1/s))^2 + (1/s)/(P + 1/s)^2 - cur,
    cur = (bt - hy/P)^2. Broadcasts; one reciprocal of P + 1/s per entry."""
    w = 1.0 / s
    inv = 1.0 / (P + w)
    return (bt - (hy + bt * w) * inv) ** 2 + w * inv * inv - (bt - hy / P) ** 2


def fixed_sum(x):
    """Sum over the last axis in a fixed pairwise order: (..., n) -> (...).

    XLA CPU picks a reduction's summation order from the whole operand's shape, so a
    plain `jnp.sum` inside a vmapped trial rounds differently when the batch changes
    (more trials, cells batched, J padded), and float ties in a choice then flip. Here
    the order is a tree of elementwise adds over halves, the same for any batch.
    """
    n = x.shape[-1]
    width = 1 << max(n - 1, 0).bit_length()  # next power of two
    x = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, width - n)])
    while x.shape[-1] > 1:
        half = x.shape[-1] // 2
        x = x[..., :half] + x[..., half:]
    return x[..., 0]


def argmax_first(x, block: int = 128):
    """Index of the first maximum of a vector (as `jnp.argmax`; all -inf gives 0).

    XLA CPU runs argmax's (value, index) pair reduction, and a min over indices where
    x equals its max, element by element (the largest single cost of a decision at
    64 x 64). Here one vectorized max runs over the whole vector in blocks, and the
    index search only over the block maxima and then inside the first block that
    holds the maximum: 4-6x faster at A = 16,384.
    """
    n = x.shape[-1]
    nb = -(-n // block)
    xb = jnp.pad(x, (0, nb * block - n), constant_values=-jnp.inf).reshape(nb, block)
    bmax = jnp.max(xb, axis=-1)
    top = jnp.max(bmax)
    first = lambda hit, size: jnp.min(jnp.where(hit, jnp.arange(size, dtype=jnp.int32), size))  # noqa
    b = first(bmax == top, nb)
    row = jax.lax.dynamic_index_in_dim(xb, jnp.minimum(b, nb - 1), 0, keepdims=False)
    return (
        jnp.minimum(b, nb - 1) * block + jnp.minimum(first(row == top, block), block - 1)
    ).astype(jnp.int32)


def current_error(beta_t, prec, hy, gamma):
    """sum_m (beta_t,m - mu_m)^2 with mu = hy / (1/gamma + prec); shape (...,)."""
    P = 1.0 / gamma + prec
    return fixed_sum((beta_t - hy / P) ** 2)


def delta_table(beta_t, prec, hy, gamma, band_var):
    """(M, B) table of per-cell error changes for one reading in each band.

    band_var (B,) are the belief's band variances.
    """
    P = 1.0 / gamma + prec
    return _delta(beta_t[:, None], hy[:, None], P[:, None], band_var[None, :])


def make_view_sum(table: ActionTable, grid: Grid, n_bands: int):
    """f(table (M, B)) -> (A,): for each action, the sum over its valid slots of
    table[cell, band], for the pyramid actions of `world.fov_table`.

    Every slot of direction d sits at a fixed offset from the agent, so the sum for all
    positions at once is a sum of 12 shifted slices of the (n2, n1) band planes,
    zero-padded by 3 so that slots outside the grid add 0: 48 elementwise adds of
    (n2, n1) planes, O(M * Q) (model §12), in slot order whatever the batch. Occlusion
    (a validity mask that is not just the grid edge) multiplies each slice by its
    static mask. (A 0/1 matrix product was O(M^2) and a gather slow on XLA CPU.)
    """
    n1, n2, M, R = grid.n1, grid.n2, grid.M, 3
    A = table.cells.shape[0]
    if A != 4 * M or table.cells.shape[1] != Q:
        raise ValueError(f"make_view_sum needs the 4*M pyramid actions; got {table.cells.shape}")
    band = np.asarray(table.band[0])
    if not (table.band == band).all() or band.max() >= n_bands:
        raise ValueError("make_view_sum needs one band per slot, the same for every action")
    valid = np.asarray(table.valid).reshape(n2, n1, 4, Q)
    inside = fov_table(grid).valid.reshape(n2, n1, 4, Q)
    masked = not np.array_equal(valid, inside)
    offsets = [fov_offsets(d) for d in range(4)]
    cells = np.asarray(table.cells).reshape(n2, n1, 4, Q)
    h, l = np.divmod(np.arange(M), n1)
    for d, (dl, dh) in enumerate(offsets):  # the table must be the stencil it claims
        expect = (h[:, None] + dh) * n1 + (l[:, None] + dl)
        ok = cells[:, :, d].reshape(M, Q) == expect
        if not ok[valid[:, :, d].reshape(M, Q)].all():
            raise ValueError("make_view_sum: the table's slots are not the pyramid offsets")
    mask = jnp.asarray(valid) if masked else None

    def view_sum(tab):
        planes = jnp.pad(tab.reshape(n2, n1, n_bands), ((R, R), (R, R), (0, 0)))
        out = []
        for d, (dl, dh) in enumerate(offsets):
            acc = None
            for q in range(Q):
                sl = planes[R + dh[q] : R + dh[q] + n2, R + dl[q] : R + dl[q] + n1, band[q]]
                if masked:
                    sl = jnp.where(mask[:, :, d, q], sl, 0.0)
                acc = sl if acc is None else acc + sl
            out.append(acc)
        return jnp.stack(out, axis=-1).reshape(A)

    return view_sum


def expected_mse_diag(beta_t, prec, hy, gamma, cells, valid, var):
    """Exact expected squared error of the updated posterior mean, one-hot sensing.

    beta_t, prec, hy, gamma: (M,); cells int (A, Q); valid bool (A, Q); var (A, Q)
    slot variances. Returns L (A,). Per-slot general form (any variances); the
    simulator uses the equivalent band table (`delta_table`).
    """
    P = 1.0 / gamma + prec
    c = jnp.where(valid, cells, 0)
    s = jnp.where(valid, var, 1.0)
    d = _delta(beta_t[c], hy[c], P[c], s)
    return current_error(beta_t, prec, hy, gamma) + jnp.sum(jnp.where(valid, d, 0.0), axis=-1)


def expected_mse_dense(beta_t, mu, cov, X, var):
    """Same quantity for dense sensing rows, by Woodbury with Q x Q solves.

    beta_t, mu: (M,); cov: (M, M) posterior covariance V; X: (A, Q, M) with zero rows
    for invalid slots; var (A, Q). A zero row's variance is replaced by 1 (it carries no
    information either way) so that G = S + X V X^T stays positive definite.
    Returns L (A,).
    """
    r0 = beta_t - mu

    def one(Xa, s):
        s = jnp.where(jnp.any(Xa != 0, axis=-1), s, 1.0)
        K = cov @ Xa.T  # (M, Q)
        G = jnp.diag(s) + Xa @ K  # (Q, Q)
        Z = cho_solve(cho_factor(G, lower=True), K.T)  # G^-1 K^T, (Q, M)
        mean_err = r0 - Z.T @ (Xa @ r0)  # beta_t - E mu'
        trace_cov = jnp.sum(s[:, None] * Z**2)  # trace(K G^-1 S G^-1 K^T)
        return jnp.sum(mean_err**2) + trace_cov

    return jax.vmap(one)(X, var)


def choose(L, dist, valid, alpha, radius=jnp.inf):
    """argmax over candidates of -L/mean_c(L) - alpha * dist/mean_c(dist).

    Candidates: the valid actions within `radius` metres of the agent (the paper's
    action set "in a fixed radius surrounding the agent's current location"; inf, the
    default, keeps every valid action, model §4), or every valid action when none lies
    that close. mean_c is the mean over the candidates (fixed-order sums, so the choice
    does not depend on the batch shape). Ties go to the lowest action index.

    The score is evaluated as mean_c(L) times itself, -L - alpha * mean_c(L) /
    mean_c(dist) * dist: the same argmax (mean_c(L) > 0), with no rounding of -L at
    alpha = 0, so that the choice is then exactly `argmin L` over the candidates, the
    shortcut NATS takes when there is no travel term. A zero mean leaves its factor 1
    (all L = 0: travel alone decides; all distances 0: the term is 0).
    """
    near = valid & (dist <= radius)
    cand = jnp.where(jnp.any(near), near, valid)
    n = jnp.maximum(jnp.sum(cand, dtype=jnp.int32), 1).astype(L.dtype)
    mL = fixed_sum(jnp.where(cand, L, 0.0)) / n
    md = fixed_sum(jnp.where(cand, dist, 0.0)) / n
    coef = alpha * jnp.where(mL > 0, mL, 1.0) / jnp.where(md > 0, md, 1.0)
    return argmax_first(jnp.where(cand, -L - coef * dist, -jnp.inf))


def choose_risk(L, dist, risk, valid, alpha, radius, w_v):
    """`choose` with STAR's risk term (model §13): argmax over the candidates of
    -L/mean_c(L) - alpha dist/mean_c(dist) - w_v risk/mean_c(risk), evaluated as in
    `choose` (times mean_c(L); a zero mean leaves its factor 1)."""
    near = valid & (dist <= radius)
    cand = jnp.where(jnp.any(near), near, valid)
    n = jnp.maximum(jnp.sum(cand, dtype=jnp.int32), 1).astype(L.dtype)
    mL = fixed_sum(jnp.where(cand, L, 0.0)) / n
    md = fixed_sum(jnp.where(cand, dist, 0.0)) / n
    mr = fixed_sum(jnp.where(cand, risk, 0.0)) / n
    scale = jnp.where(mL > 0, mL, 1.0)
    coef = alpha * scale / jnp.where(md > 0, md, 1.0)
    coef_r = w_v * scale / jnp.where(mr > 0, mr, 1.0)
    return argmax_first(jnp.where(cand, -L - coef * dist - coef_r * risk, -jnp.inf))


def choose_travel(L, dist_of, valid, alpha, radius):
    """NATS's choice: `choose`, or argmin L over the valid actions when there is no
    travel term (alpha 0, radius inf), which is exactly what `choose` gives then; the
    shortcut skips the means and the distances (dist_of() -> (A,) metres, evaluated only
    on the travel branch), a third of a decision on the paper cell. A real branch where
    alpha and radius are not batched (the simulator shares them over a program's cells,
    programs.CELL_AXES)."""
    return jax.lax.cond(
        (alpha == 0) & (radius == jnp.inf),
        lambda: argmax_first(jnp.where(valid, -L, -jnp.inf)),
        lambda: choose(L, dist_of(), valid, alpha, radius),
    )
