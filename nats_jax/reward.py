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
from jax.scipy.special import ndtr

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


def folded_normal_mean(mu, var):
    """E|b| for b ~ N(mu, var), var > 0: sqrt(var) sqrt(2/pi) exp(-mu^2 / (2 var))
    + mu (1 - 2 Phi(-mu / sqrt(var)))."""
    sd = jnp.sqrt(var)
    return sd * np.sqrt(2.0 / np.pi) * jnp.exp(-(mu * mu) / (2.0 * var)) + mu * (
        1.0 - 2.0 * ndtr(-mu / sd)
    )


def threat_level(mu, var, read, prior):
    """STAR's threat level q_c of each cell (model §13, the STAR code's
    `get_visibility_cost`): for a cell read at least once (`read`), the folded-normal
    mean E|beta_c| under the posterior N(mu_c, var_c), clipped to [0, 1], or to
    [0, prior] where the posterior mean is 0 (pruned, or no signal in its readings);
    `prior` (`reward.threat_prior`) for a cell never read."""
    q = folded_normal_mean(mu, var)
    q = jnp.clip(q, 0.0, jnp.where(mu == 0, prior, 1.0))
    return jnp.where(read, q, prior)


NORMALIZE = ("mean", "ptp")  # `reward.normalize` (model §4, §13)


def normalize_ptp(x, cand):
    """The GUTS/STAR code's `normalize_ptp` over the candidates (model §13):
    (x - min_c x) / (max_c x - min_c x), x left as is where max_c x = min_c x (a
    constant term then shifts every score alike). Only candidates (bool, x's shape)
    enter the min and the max; min and max are exact, so the result does not depend on
    the batch shape."""
    lo = jnp.min(jnp.where(cand, x, jnp.inf))
    hi = jnp.max(jnp.where(cand, x, -jnp.inf))
    span = hi - lo
    wide = span > 0
    return jnp.where(wide, (x - lo) / jnp.where(wide, span, 1.0), x)


def score(L, cand, terms=(), normalize: str = "mean"):
    """The NATS score of every action (model §4, §13): -n(L) - sum_i w_i n(x_i) over the
    weighted terms ((w_i, x_i), ...): travel (alpha, dist), STAR's risk (w_v, risk).

    normalize (static): "mean", n(x) = x / mean_c(x) over the candidates (the NATS
    paper), evaluated as mean_c(L) times the score, -L - sum_i w_i mean_c(L) /
    mean_c(x_i) x_i (the same argmax as mean_c(L) > 0, and no rounding of -L), a zero
    mean leaving its factor 1 (fixed-order sums, so the score does not depend on the
    batch shape); "ptp", n = `normalize_ptp` (the GUTS/STAR code). Scores outside the
    candidates are meaningless: mask them before the argmax."""
    if normalize == "ptp":
        s = -normalize_ptp(L, cand)
        for w, x in terms:
            s = s - w * normalize_ptp(x, cand)
        return s
    if normalize != "mean":
        raise ValueError(f"reward.normalize must be one of {NORMALIZE}; got {normalize!r}")
    n = jnp.maximum(jnp.sum(cand, dtype=jnp.int32), 1).astype(L.dtype)
    mL = fixed_sum(jnp.where(cand, L, 0.0)) / n
    scale = jnp.where(mL > 0, mL, 1.0)
    s = -L
    for w, x in terms:
        mx = fixed_sum(jnp.where(cand, x, 0.0)) / n
        s = s - (w * scale / jnp.where(mx > 0, mx, 1.0)) * x
    return s


def candidates(dist, valid, radius):
    """The valid actions within `radius` metres of the agent (the paper's action set "in
    a fixed radius surrounding the agent's current location"; inf keeps every valid
    action, model §4), or every valid action when none lies that close."""
    near = valid & (dist <= radius)
    return jnp.where(jnp.any(near), near, valid)


def choose(L, dist, valid, alpha, radius=jnp.inf, normalize: str = "mean"):
    """argmax over the candidates (`candidates`) of `score`: -n(L) - alpha n(dist).
    Ties go to the lowest action index.

    With normalize "mean" the score is evaluated as mean_c(L) times itself (`score`),
    so that at alpha = 0 the choice is exactly `argmin L` over the candidates, the
    shortcut NATS takes when there is no travel term. A zero mean leaves its factor 1
    (all L = 0: travel alone decides; all distances 0: the term is 0).
    """
    cand = candidates(dist, valid, radius)
    s = score(L, cand, ((alpha, dist),), normalize)
    return argmax_first(jnp.where(cand, s, -jnp.inf))


def choose_risk(L, dist, risk, valid, alpha, radius, w_v, normalize: str = "mean"):
    """`choose` with STAR's risk term (model §13): argmax over the candidates of
    -n(L) - alpha n(dist) - w_v n(risk) (`score`)."""
    cand = candidates(dist, valid, radius)
    s = score(L, cand, ((alpha, dist), (w_v, risk)), normalize)
    return argmax_first(jnp.where(cand, s, -jnp.inf))


def choose_travel(L, dist_of, valid, alpha, radius, normalize: str = "mean"):
    """NATS's choice: `choose`, or argmin L over the valid actions when there is no
    travel term (alpha 0, radius inf), which is exactly what `choose` gives then (with
    "ptp" too: -n(L) is decreasing in L; the shortcut does not round n(L)); the
    shortcut skips the means and the distances (dist_of() -> (A,) metres, evaluated only
    on the travel branch), a third of a decision on the paper cell. A real branch where
    alpha and radius are not batched (the simulator shares them over a program's cells,
    programs.CELL_AXES)."""
    return jax.lax.cond(
        (alpha == 0) & (radius == jnp.inf),
        lambda: argmax_first(jnp.where(valid, -L, -jnp.inf)),
        lambda: choose(L, dist_of(), valid, alpha, radius, normalize),
    )
