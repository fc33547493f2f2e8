"""Region sensing (model §11): box actions, the dense SBL belief, the one-row reward.

`make(spec, grid)` is the sensor (nats_jax.sensing): its statistics are the readings'
rows by action and scale (`Stats`), gathered from the history, so the loop keeps no
per-cell sums.

An action senses an s x s square with one reading y = x . beta + N(0, sigma2), row
x = 1/s on the square's cells (||x|| = 1); with `sensing.shapes=rectangles` (SPATS's
action set) every h x w rectangle with h and w in `sensing.sides`, x = 1/sqrt(h w). The
belief is SBL (model §3) on dense rows.

The posterior works in measurement space: with Z (R, M) the visible rows scaled by
1/sqrt(sigma2) (zero rows for readings not seen) and u (R,) the readings scaled alike,
K = I + Z Gamma Z^T (R x R) is factored, K = L L^T, W = L^-1 (`inverse_cholesky`), and
with C = W Z

    V = Gamma - Gamma C^T C Gamma,   mu = Gamma C^T W u,

the same posterior as the Cholesky of diag(1/gamma) + Z^T Z (model §11) by Woodbury's
identity, at O(R^2 M) per EM sweep instead of O(M^3) while R <= M. Rows are boxes, so
Z Gamma Z^T is gamma's sums over the boxes' pairwise intersections (`box_gram`, from
a table of window sums, O(S^2 M + R^2)); C = W Z stays a matrix product (the box forms
of diag(Z^T K^-1 Z) cancel in float32, docs/results/region.md). K >= I for any
gamma, so its factor never breaks down; padded and unseen rows are zero rows (an
identity block of K, exactly inert). The simulator passes only the first R rows of the
history that can hold a reading at this step (multiples of 16 up to T,
`Simulator.row_buckets`, `Hints.row_buckets`), so early
decisions cost little.

Float32: the variance gamma - gamma^2 ||C e_m||^2 cancels when gamma is huge and the cell is
well observed; with gamma0 <= 1e4 it is accurate to ~1e-5 (float64 agrees, tested), at
the default gamma0 = 1e8 it is not, so `sensing=region` sets sbl.gamma0 = 1e4 and
validation refuses a larger gamma0 in float32. K's condition number grows with
gamma / sigma2 (repeated and nested squares): at 1e4 / 0.005 it reaches ~1e7 and float32
Schur complements can lose positivity; the factor's leaves (`_leaf_inverse`) treat
pivots below 1 (impossible in real arithmetic: S >= I) as dependent rows, and
validation refuses gamma0 / sigma2 > RATIO in
float32.

All functions are pure and un-jitted; the simulator vmaps them over agents and trials.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax.sensing import BeliefModel, Hints, History, Sensor, table_distances
from nats_jax.types import EMPTY
from nats_jax.world import ActionTable, Grid

SIDES = (1, 2, 4, 8)  # model §11's default sensing.sides
GAMMA0 = 1.0e4  # the region default of sbl.gamma0, and the float32 bound (see above)
# Float32: the largest gamma0 / sigma2 (K's condition grows with it; beyond, the factor's
# Schur complements lose positivity even with `_leaf_inverse`'s rule, measured).
RATIO = 2.0e6
REGION_CHUNK = 32  # trials per chunk (Hints.trial_chunk, see `make`)
# Grids of at least BOX_CELLS cells form K from box sums (`box_gram`); below, the dense
# product is cheaper on XLA CPU (8 x 8: the window table and the gather cost more than
# the R^2 M product) and a trial's results stay those of the dense form to the bit.
BOX_CELLS = 256


SHAPES = ("squares", "rectangles")  # sensing.shapes (default squares)


class Shapes(NamedTuple):
    """The box actions of a grid: each an h x w rectangle, h and w from the sides (squares:
    h = w). model §11 order: size (sizes in order), then h0, then l0."""

    l0: np.ndarray  # int (A,) left column
    h0: np.ndarray  # int (A,) top row
    w: np.ndarray  # int (A,) width (columns)
    h: np.ndarray  # int (A,) height (rows)
    sizes: tuple  # the (h, w) sizes that fit, in order


def _boxes_of(n1: int, n2: int, sizes) -> Shapes:
    l0, h0, w, h = [], [], [], []
    for hs, ws in sizes:
        hh, ll = np.meshgrid(np.arange(n2 - hs + 1), np.arange(n1 - ws + 1), indexing="ij")
        l0.append(ll.ravel())
        h0.append(hh.ravel())
        w.append(np.full(ll.size, ws))
        h.append(np.full(ll.size, hs))
    cat = lambda xs: np.concatenate(xs) if xs else np.zeros(0, int)  # noqa: E731
    return Shapes(cat(l0), cat(h0), cat(w), cat(h), tuple(sizes))


def squares(n1: int, n2: int, sides=SIDES) -> Shapes:
    """Every s x s square inside the grid for each s in `sides` that fits."""
    fit = [int(x) for x in sides if 1 <= x <= min(n1, n2)]
    return _boxes_of(n1, n2, [(x, x) for x in fit])


def rectangles(n1: int, n2: int, sides=SIDES) -> Shapes:
    """Every h x w rectangle inside the grid with h and w each in `sides` (that fit:
    h <= n2, w <= n1), sizes ordered by h, then w, as listed."""
    hs = [int(x) for x in sides if 1 <= x <= n2]
    ws = [int(x) for x in sides if 1 <= x <= n1]
    return _boxes_of(n1, n2, [(a, b) for a in hs for b in ws])


def shapes(n1: int, n2: int, sides=SIDES, kind: str = "squares") -> Shapes:
    """The actions of `sensing.shapes` = kind (`squares` or `rectangles`)."""
    return (rectangles if kind == "rectangles" else squares)(n1, n2, sides)


def rows(grid: Grid, sq: Shapes) -> np.ndarray:
    """(A, M) the sensing rows: 1/sqrt(h w) on each box's cells (cell m = h * n1 + l)."""
    X = np.zeros((sq.l0.size, grid.n2, grid.n1), np.float32)
    for a, (l, t, w, h) in enumerate(zip(sq.l0, sq.h0, sq.w, sq.h)):
        X[a, t : t + h, l : l + w] = 1.0 / np.sqrt(w * h)
    return X.reshape(sq.l0.size, grid.M)


def table(grid: Grid, sides=SIDES, kind: str = "squares") -> ActionTable:
    """The box actions as an ActionTable: Q = (largest h w) slots listing each box's
    cells (M past its h*w cells), one band (0), and the agent's cell
    (l0 + (w-1)//2, h0 + (h-1)//2)."""
    sq = shapes(grid.n1, grid.n2, sides, kind)
    A, Q = sq.l0.size, max((a * b for a, b in sq.sizes), default=1)
    cells = np.full((A, Q), grid.M, np.int32)
    for a, (l, t, w, h) in enumerate(zip(sq.l0, sq.h0, sq.w, sq.h)):
        hh, ll = np.meshgrid(np.arange(t, t + h), np.arange(l, l + w), indexing="ij")
        cells[a, : w * h] = (hh * grid.n1 + ll).ravel()
    valid = cells < grid.M
    pos = (sq.h0 + (sq.h - 1) // 2) * grid.n1 + sq.l0 + (sq.w - 1) // 2
    return ActionTable(
        cells=cells,
        band=np.zeros((A, Q), np.int32),
        valid=valid,
        any_valid=valid.any(axis=1),
        pos=pos.astype(np.int32),
    )


def _window_sums(G, axis: int, sides) -> dict:
    """{s: sums of s consecutive entries along `axis`} for each s in sides, from window
    sums of doubling length (s = 1, 2, 4, ... combined by s's binary digits): a fixed
    order of adds, no cancellation, O(log s) slices per side."""
    n = G.shape[axis]
    take = lambda x, i, m: jax.lax.slice_in_dim(x, i, i + m, axis=axis % x.ndim)  # noqa: E731
    power = {1: G}
    while 2 * max(power) <= max(sides):
        p = max(power)
        power[2 * p] = take(power[p], 0, n - 2 * p + 1) + take(power[p], p, n - 2 * p + 1)
    out = {}
    for s in sides:
        m, acc, at = n - s + 1, None, 0
        for p in sorted(power, reverse=True):
            if s - at >= p:
                part = take(power[p], at, m)
                acc, at = part if acc is None else acc + part, at + p
        out[s] = acc
    return out


def box_sums(F, n1: int, n2: int, sizes) -> jax.Array:
    """x_a . f for every box action a, for each f along F's last axis (M cells):
    (..., M) -> (..., A). sizes: the (h, w) sizes in order (`Shapes.sizes`). Window sums
    along l, then along h (`_window_sums`)."""
    G = F.reshape(F.shape[:-1] + (n2, n1))
    along_l = _window_sums(G, -1, sorted({w for _, w in sizes}))
    out = []
    for h, w in sizes:
        box = _window_sums(along_l[w], -2, (h,))[h]
        out.append(box.reshape(F.shape[:-1] + (-1,)) / float(np.sqrt(h * w)))
    return jnp.concatenate(out, axis=-1)


class Rows(NamedTuple):
    """Readings' rows by their boxes: row r is scale_r x_{action_r}, scale_r =
    1/sqrt(sigma2) for a reading seen and 0 for one not seen or not made."""

    action: jax.Array  # int32 (R,)
    scale: jax.Array  # (R,)


class Stats(NamedTuple):
    """The sensor's statistics ("rows" family): the rows and the readings y_r scale_r."""

    rows: Rows
    u: jax.Array  # (R,)


class Posterior(NamedTuple):
    """Dense SBL posterior of rows Z: V = diag(gamma) - D^T D."""

    mu: jax.Array  # (M,)
    var: jax.Array  # (M,) diag(V)
    gamma: jax.Array  # (M,)
    D: jax.Array  # (R, M) C Gamma, C = W Z
    W: jax.Array  # (R, R) W = L^-1, L the lower Cholesky factor of K = I + Z Gamma Z^T


LEAF = 8  # `inverse_cholesky` inverts blocks of at most this size in a loop (`_leaf_inverse`)


def _leaf_inverse(S) -> jax.Array:
    """W = L^-1 for the lower Cholesky factor L of a leaf S >= I (any Schur complement of
    K = I + Z Gamma Z^T), a column of L and a row of W per step: at step k, column k of L
    completes row k of L, so W_k = (e_k - sum_{j<k} L_kj W_j) / L_kk. A pivot below 1,
    impossible in real arithmetic, marks a row that float32 rounding made dependent on
    the rows before it: it gets pivot 1 and no coupling to the rows after (its
    information is already in theirs); in real arithmetic the rule never triggers. Plain
    array operations in a fori_loop, no library call (LAPACK's Cholesky and XLA CPU's
    triangular solve stall on two host devices, docs/repro/two_host_devices.py); not
    unrolled (unrolled leaves took 7x the compile time of a 16 x 16 program)."""
    n = S.shape[-1]
    at = jnp.arange(n)
    eye = jnp.eye(n, dtype=S.dtype)

    def step(k, carry):
        S, L, W = carry
        d = S[..., k, k]
        col = jnp.where(at >= k, S[..., :, k], 0.0) / jnp.sqrt(jnp.maximum(d, 1.0))[..., None]
        col = jnp.where((d < 1.0)[..., None], eye[k], col)
        L = L.at[..., :, k].set(col)
        lk = jnp.where(at < k, L[..., k, :], 0.0)  # row k of L left of the diagonal
        wk = (eye[k] - jnp.sum(lk[..., :, None] * W, axis=-2)) / col[..., k, None]
        return S - col[..., :, None] * col[..., None, :], L, W.at[..., k, :].set(wk)

    zero = jnp.zeros_like(S)
    return jax.lax.fori_loop(0, n, step, (S, zero, zero))[2]


def inverse_cholesky(K) -> jax.Array:
    """W = L^-1 for the lower Cholesky factor L of K = I + Z Gamma Z^T (..., n, n), by
    halves: with K = [[A, B^T], [B, C]], W_A = L_A^-1 (recursively), L_21 = B W_A^T, the
    Schur complement S = C - L_21 L_21^T, W_S = L_S^-1 (recursively) and
    W = [[W_A, 0], [-W_S L_21 W_A, W_S]]. Blocks of at most LEAF rows are inverted by
    `_leaf_inverse`; the rest is batched matrix products, so no library call: region
    programs run on every CPU host device. Two equal halves are inverted by one traced
    block (a scan of two steps), so a program holds one copy of each level of the
    recursion, not one per block (a 128-row factor: 4 levels and one leaf, not 15
    products and 16 leaves; the same arithmetic, so the same bits). ||W K W^T - I|| ~
    4e-7 in float32 at 64-128 rows (LAPACK's Cholesky and triangular solve: 3e-7).

    Every Schur complement S of K satisfies S >= I (K >= I, so (K^-1)_22 <= I), so every
    pivot is >= 1; where float32 rounding leaves one below 1 (K's condition grows with
    gamma / sigma2), `_leaf_inverse` treats its row as dependent instead of breaking
    down."""
    n = K.shape[-1]
    if n <= LEAF:
        return _leaf_inverse(K)
    h = n // 2
    A, B, C = K[..., :h, :h], K[..., h:, :h], K[..., h:, h:]
    T = lambda X: jnp.swapaxes(X, -1, -2)  # noqa: E731
    if n != 2 * h:
        WA = inverse_cholesky(A)
        L21 = B @ T(WA)
        WS = inverse_cholesky(C - L21 @ T(L21))
    else:
        # Equal halves: step 0 inverts A, step 1 the Schur complement of step 0's W_A.
        def schur(WA):
            L21 = B @ T(WA)
            return C - L21 @ T(L21), L21

        def half(carry, i):
            X, L21 = jax.lax.cond(i == 0, lambda WA: (A, jnp.zeros_like(B)), schur, carry[0])
            W = inverse_cholesky(X)
            return (W, L21), W

        (_, L21), Ws = jax.lax.scan(half, (jnp.zeros_like(A), jnp.zeros_like(B)), jnp.arange(2))
        WA, WS = Ws[0], Ws[1]
    top = jnp.concatenate([WA, jnp.zeros(K.shape[:-2] + (h, n - h), K.dtype)], axis=-1)
    return jnp.concatenate([top, jnp.concatenate([-(WS @ L21) @ WA, WS], axis=-1)], axis=-2)


class Boxes(NamedTuple):
    """The actions' boxes (`Shapes`) on a grid, for box sums of gamma (`window_table`,
    `box_gram`)."""

    sq: Shapes
    n1: int
    n2: int
    smax: int  # the largest side: every intersection of two boxes fits in smax x smax


def boxes(grid: Grid, sq: Shapes) -> Boxes:
    smax = max((max(a, b) for a, b in sq.sizes), default=1)
    return Boxes(sq, grid.n1, grid.n2, smax)


def _band(n: int, S: int) -> np.ndarray:
    """(n, S n) 0/1: column (w - 1) n + l sums entries l .. l + w - 1 (w = 1 .. S; the
    entries past n are absent)."""
    out = np.zeros((n, S, n), np.float32)
    for w in range(1, S + 1):
        for l in range(n):
            out[l : l + w, w - 1, l] = 1.0
    return out.reshape(n, S * n)


def window_table(gamma, bx: Boxes) -> jax.Array:
    """Flat (S S M + 1,) table of gamma's sums over every h x w rectangle, h, w <= S =
    bx.smax: entry ((h-1) n2 + t) S n1 + (w-1) n1 + l sums rows t .. t+h-1, columns
    l .. l+w-1; a last 0 for empty intersections. Sums of positive terms (two products
    with 0/1 bands), so float32 is accurate to a few ulps of each sum, with no
    cancellation (a summed-area table would difference large prefix sums)."""
    S, n1, n2 = bx.smax, bx.n1, bx.n2
    G = gamma.reshape(n2, n1)
    lw = jnp.asarray(_band(n1, S), gamma.dtype)
    lh = jnp.asarray(_band(n2, S), gamma.dtype)
    T = lh.T @ (G @ lw)  # (S n2, S n1)
    return jnp.concatenate([T.reshape(-1), jnp.zeros(1, gamma.dtype)])


def pair_index(bx: Boxes, action) -> jax.Array:
    """int32 (R, R): where `window_table` holds the sum over the intersection of the
    boxes of actions action_i and action_j (a rectangle; the table's last entry, 0,
    where they do not meet)."""
    sq = bx.sq
    l0, h0, bw, bh = (jnp.asarray(v, jnp.int32)[action] for v in (sq.l0, sq.h0, sq.w, sq.h))
    lo_l = jnp.maximum(l0[:, None], l0[None])
    lo_h = jnp.maximum(h0[:, None], h0[None])
    w = jnp.minimum((l0 + bw)[:, None], (l0 + bw)[None]) - lo_l
    h = jnp.minimum((h0 + bh)[:, None], (h0 + bh)[None]) - lo_h
    S, n1, n2 = bx.smax, bx.n1, bx.n2
    at = (((h - 1) * n2 + lo_h) * S + (w - 1)) * n1 + lo_l
    return jnp.where((w > 0) & (h > 0), at, S * S * n1 * n2).astype(jnp.int32)


def box_gram(bx: Boxes, action, scale):
    """gamma -> Z Gamma Z^T (R, R) for rows Z_r = scale_r x_{action_r}: entry (i, j) is
    scale_i scale_j / sqrt(h_i w_i h_j w_j) times gamma's sum over the intersection of
    the two boxes, read from `window_table` (O(S^2 M + R^2) per E-step, not R^2 M). The
    indices and scales are formed once (they do not change over EM)."""
    at = pair_index(bx, action)
    c = scale / jnp.asarray(np.sqrt(bx.sq.w * bx.sq.h), scale.dtype)[action]
    cc = c[:, None] * c[None]

    def gram(gamma):
        return cc * window_table(gamma, bx)[at]

    return gram


def _dense_gram(Z):
    return lambda gamma: (Z * gamma) @ Z.T


def _e_step(Z, u, gamma, gram):
    R = Z.shape[-2]
    K = jnp.eye(R, dtype=Z.dtype) + gram(gamma)
    W = inverse_cholesky(K)
    D = (W @ Z) * gamma
    mu = D.T @ (W @ u)
    # 0 < V_mm <= gamma_m exactly; clipped against rounding.
    var = jnp.clip(gamma - jnp.sum(D * D, axis=0), 0.0, gamma)
    return mu, var, D, W


def posterior_rows(
    Z, u, *, a=0.1, b=1.0, gamma0=GAMMA0, em_iters: int = 30, gram=None
) -> Posterior:
    """SBL posterior (model §3, dense E-step of model §11) of whitened rows Z (R, M) and
    readings u (R,) (row and reading of a measurement divided by the noise standard
    deviation; zero rows carry nothing). EM from gamma0 for em_iters sweeps, then a
    final E-step, as `sbl.posterior_diag`. gram: gamma -> Z Gamma Z^T (the box sums of
    `box_gram` for box rows; None: the dense product)."""
    c = 1.0 + 2.0 * a
    gram = _dense_gram(Z) if gram is None else gram

    def em(carry, _):
        # One E-step per sweep and the final one in the same body: the posterior of
        # the gamma it read is carried, so the program holds one E-step, not two.
        gamma = carry[0]
        mu, var, D, W = _e_step(Z, u, gamma, gram)
        return ((var + mu * mu + 2.0 * b) / c, Posterior(mu, var, gamma, D, W)), None

    R, M = Z.shape[-2:]
    g0 = jnp.full(M, gamma0, Z.dtype)
    zero = jnp.zeros((M,), Z.dtype)
    empty = Posterior(zero, zero, zero, jnp.zeros((R, M), Z.dtype), jnp.zeros((R, R), Z.dtype))
    (_, post), _ = jax.lax.scan(em, (g0, empty), None, length=em_iters + 1)
    return post


def posterior_cov(post: Posterior) -> jax.Array:
    """(M, M) the posterior covariance V."""
    return jnp.diag(post.gamma) - post.D.T @ post.D


def thompson_rows(key, post: Posterior) -> jax.Array:
    """A draw from N(mu, V) in measurement space (Matheron's rule): with xi ~ N(0, Gamma)
    and e ~ N(0, I_R), beta_t = mu + xi - Gamma Z^T K^-1 (Z xi + e)
    = mu + xi - D^T L^-1 (Z xi + e), using W = L^-1 from the posterior.

    model §11 writes the draw as mu + L_A^-T z with L_A L_A^T = diag(1/gamma) + Z^T Z;
    both are exact draws of the same Gaussian (the Monte Carlo test checks mean and
    covariance). The (M, M) factor L_A costs O(M^3) per decision, and inside the event
    loop its LAPACK call stalled XLA's CPU runtime (jax 0.10.2: all threads waiting,
    16 x 16, batches of 8 trials); this one is O(R M)."""
    k1, k2 = jax.random.split(key)
    xi = jnp.sqrt(post.gamma) * jax.random.normal(k1, post.mu.shape, post.mu.dtype)
    e = jax.random.normal(k2, post.W.shape[:1], post.mu.dtype)
    # Z xi = L C xi and C = D / gamma, so L^-1 (Z xi + e) = D (xi / gamma) + W e.
    w = post.D @ (xi / post.gamma) + post.W @ e
    return post.mu + xi - post.D.T @ w


def expected_error(beta_t, post: Posterior, sigma2, box, X) -> jax.Array:
    """L(a) of model §11 for every box action: with v = V x, g = sigma2 + x.v,
    r = beta_t - mu, L(a) = ||r - v (x.r)/g||^2 + sigma2 ||v||^2 / g^2.

    box: F (..., M) -> (..., A) box sums (`box_sums`); X (A, M) the rows. With
    V = Gamma - D^T D, the columns V x_a are W = Gamma X^T - D^T B for B = D X^T, the
    box sums of D's R rows (R images, not V's M); x.V.x = x.Gamma.x - ||B_a||^2. One
    (M, R) x (R, A) product and O(M A) elementwise work: at 16 x 16 0.17 / 0.25 / 0.68 ms
    per trial with 16 / 64 / 128 rows, where box sums of the (M, M) V took 0.8-1.0 ms."""
    r = beta_t - post.mu
    B = box(post.D)  # (R, A): D x_a
    W = post.gamma[:, None] * X.T - post.D.T @ B  # (M, A): V x_a
    xv = quad_forms(post, B, X)  # x_a . V x_a
    vv = jnp.sum(W * W, axis=0)  # ||V x_a||^2
    vr = r @ W  # r . V x_a
    xr = box(r)  # x_a . r
    g = sigma2 + xv
    return jnp.sum(r * r) - 2.0 * xr * vr / g + (xr * xr + sigma2) * vv / (g * g)


def quad_forms(post: Posterior, B, X) -> jax.Array:
    """x_a . V x_a for every box action (A,): x.Gamma.x - ||D x_a||^2, with B = D X^T
    (R, A) the box sums of D's rows and X (A, M) the rows; no (M, M) V. Not clipped:
    rounding can leave it a hair below 0."""
    return (X * X) @ post.gamma - jnp.sum(B * B, axis=0)


def sides_of(spec) -> tuple:
    """The sides `spec` asks for (`sensing.sides`, default SIDES)."""
    return tuple(dict(spec.sensor_options).get("sides", SIDES))


def shapes_of(spec) -> str:
    """The box shapes `spec` asks for (`sensing.shapes`, default squares)."""
    return str(dict(spec.sensor_options).get("shapes", "squares"))


def validate(spec, params, options: dict):
    """This sensor's own rules, as (key, value, allowed) of the first broken one (None:
    all hold): `shapes` one of SHAPES; `sides` a list of integers >= 1 of which one fits
    the grid; plain Gaussian noise; no terrain; in float32 a gamma0 of at most GAMMA0
    (the E-step cancels beyond, see the module docstring) and gamma0 / sigma2 of at
    most RATIO. Sides starting with 1 give single-cell actions (`Sensor.point`), which
    a policy may need (it refuses the sensor itself)."""
    kind = options.get("shapes", "squares")
    if kind not in SHAPES:
        return "sensing.shapes", kind, " | ".join(SHAPES)
    sides = options.get("sides", SIDES)
    allowed = "a list of integer square sides >= 1"
    if isinstance(sides, (str, bytes)) or not hasattr(sides, "__iter__"):
        return "sensing.sides", sides, allowed
    sides = list(sides)
    if not all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in sides):
        return "sensing.sides", sides, allowed
    fit = shapes(spec.n1, spec.n2, sides, kind).sizes
    if not fit:
        return (
            "sensing.sides",
            sides,
            f"at least one side <= min(grid.n1, grid.n2) = {min(spec.n1, spec.n2)}",
        )
    unknown = sorted(set(options) - {"sides", "shapes"})
    if unknown:
        return (
            f"sensing.{unknown[0]}",
            options[unknown[0]],
            "no such key (sensing=region has: sides, shapes)",
        )
    if spec.one_sided:
        return (
            "noise.model",
            "one_sided",
            "gaussian with sensing=region (a region reading is x . beta + N(0, sigma2))",
        )
    if spec.terrain is not None:
        return "terrain.kind", spec.terrain.kind, "none with sensing=region"
    gamma0 = float(params.gamma0)
    if params.gamma0.dtype != jnp.float64 and gamma0 > GAMMA0:
        return (
            "sbl.gamma0",
            gamma0,
            f"<= {GAMMA0:g} with sensing=region in float32 (precision=float64 for more)",
        )
    sigma2 = float(params.sigma2)
    if params.gamma0.dtype != jnp.float64 and gamma0 > RATIO * sigma2 * (1 + 1e-6):
        return (
            "noise.sigma2",
            sigma2,
            f">= sbl.gamma0 / {RATIO:g} = {gamma0 / RATIO:.3g} with sensing=region in float32 "
            "(K's factor breaks down beyond; a smaller sbl.gamma0 or precision=float64)",
        )
    return None


def held_gamma(X, bx: Boxes, M: int):
    """fixed(post, stats) -> Posterior: model §11's E-step of the rows `stats` with the
    prior variances of `post` held (model §15's frozen-Gamma model; X (A, M) the rows)."""

    def fixed(post: Posterior, stats: Stats) -> Posterior:
        rows = stats.rows
        Z = X[rows.action] * rows.scale[:, None]
        gram = box_gram(bx, rows.action, rows.scale) if M >= BOX_CELLS else _dense_gram(Z)
        mu, var, D, W = _e_step(Z, stats.u, post.gamma, gram)
        return Posterior(mu, var, post.gamma, D, W)

    return fixed


def make(spec, grid: Grid, visibility=None) -> Sensor:
    """Region sensing (model §11) on `grid`: the squares of `sensing.sides` that fit
    (`sensing.shapes=rectangles`: every h x w rectangle with h, w in the sides). No
    occlusion (validation refuses a terrain)."""
    sq = shapes(grid.n1, grid.n2, sides_of(spec), shapes_of(spec))
    tab = table(grid, sides_of(spec), shapes_of(spec))
    X, bx, A = jnp.asarray(rows(grid, sq)), boxes(grid, sq), tab.pos.size

    def box(F):
        return box_sums(F, grid.n1, grid.n2, sq.sizes)

    def measure(key, beta, a, params):
        # One reading x_a . beta + N(0, sigma2); its statistics are kept under the action.
        n = jax.random.normal(key, (), beta.dtype)
        y = (X[a] @ beta + jnp.sqrt(params.sigma2) * n)[None]
        return a[None], jnp.zeros(1, jnp.int32), jnp.ones(1, bool), y

    def belief_var(params):
        return jnp.broadcast_to(params.sigma2, params.band_scale.shape)

    def rows_of(hist: History, n_rows: int, seen=None) -> Stats:
        """The first n_rows measurements of the history as rows (action, scale) and
        readings, over the noise standard deviation; rows not `seen` or not yet
        measured (weight 0) have scale 0."""
        w, wy = hist.w[:n_rows, 0], hist.wy[:n_rows, 0]
        if seen is not None:
            w, wy = jnp.where(seen, w, 0.0), jnp.where(seen, wy, 0.0)
        sw = jnp.sqrt(w)
        u = jnp.where(w > 0, wy / jnp.where(w > 0, sw, 1.0), 0.0)
        return Stats(Rows(hist.action[:n_rows], sw), u)

    def pooled(sums, hist: History, n_rows, n_done=None):
        # n_done None: every written row (rows not yet written have scale 0 already).
        st = rows_of(hist, n_rows)
        if n_done is None:
            return st
        seen = jnp.arange(st.u.shape[0]) < n_done
        return Stats(Rows(st.rows.action, st.rows.scale * seen), st.u * seen)

    def gather(hist: History, seen, n_rows):
        return rows_of(hist, n_rows, seen[:n_rows])

    def posterior(rows: Rows, u, params):
        Z = X[rows.action] * rows.scale[:, None]
        return posterior_rows(
            Z,
            u,
            a=params.a,
            b=params.b,
            gamma0=params.gamma0,
            em_iters=spec.em_iters,
            gram=box_gram(bx, rows.action, rows.scale) if grid.M >= BOX_CELLS else None,
        )

    def expected(bt, post, stats, var):
        return expected_error(bt, post, var[0], box, X)

    def information(post, stats, var):
        # The information of one reading: 0.5 log(1 + x.V.x / sigma2) (model §5's IG on
        # one dense row).
        xvx = jnp.maximum(quad_forms(post, box(post.D), X), 0.0)
        return 0.5 * jnp.log1p(xvx / var[0])

    model = BeliefModel(
        stats="rows",
        running=False,
        empty=lambda dtype: EMPTY,  # no running sums: the history is read
        add=lambda cells, w, wy: EMPTY,
        pooled=pooled,
        gather=gather,
        posterior=posterior,
        mean=lambda post: post.mu,
        draw=lambda key, post, stats: thompson_rows(key, post),
        expected_error=expected,
        information=information,
        fixed=held_gamma(X, bx, grid.M),
    )
    M = grid.M

    def temp_floats(spec):  # V x_a for every action, V, and the rows' factors
        return M * A + 2 * M * M + 3 * spec.T * M + spec.T**2

    cells_of, valid_of = jnp.asarray(tab.cells), jnp.asarray(tab.valid)

    def render(a):
        return jnp.zeros(M + 1, bool).at[cells_of[a]].set(valid_of[a])[:M]

    def point():
        # The 1 x 1 boxes come first, box h * n1 + l on cell h * n1 + l.
        return sensor, jnp.arange(M, dtype=jnp.int32)

    sensor = Sensor(
        name="region",
        grid=grid,
        table=tab,
        slots=1,
        measure=measure,
        belief_var=belief_var,
        distances=table_distances(grid, tab),
        model=model,
        # One cell at a time in chunks of REGION_CHUNK trials per device: the dense E-step's
        # working set stays in cache (16 x 16, T = 128: 187 decisions/s in chunks of 32, 146
        # in one batch of 256), and a trial's arrays do not depend on the sweep's other cells,
        # the host devices or, from 32 trials on, `trials` (float32 products round by batch).
        hints=Hints(
            trial_chunk=REGION_CHUNK,
            row_buckets=True,
            temp_floats=temp_floats,
            band_scale=False,  # one band, variance sigma2 (model §11)
        ),
        point=point if sq.sizes and sq.sizes[0] == (1, 1) else None,
        render=render,
    )
    return sensor
