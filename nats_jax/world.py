"""The world: grid geometry, the action table, the sparse signal and the sensor (model §2).

Geometry is static: it depends only on the grid shape (and, later, a visibility
matrix), so it is built once in NumPy and closed over by the compiled program.
Everything numeric (k, noise level, band scales) is traced.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Q = 12  # slots per field of view
N_BANDS = 3  # depth bands (slot rows 1, 2, 3)

# Field-of-view slot offsets (dl, dh) per direction, exactly as model §2 lists them:
# rows at distance 1, 2, 3 with 2, 4, 6 cells. East and west are north turned by a
# quarter; south is north turned by a half with each row listed left to right.
_DL_N = [-1, 0, -2, -1, 0, 1, -3, -2, -1, 0, 1, 2]
_DH_N = [1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3]
_FOV = {
    0: (_DL_N, _DH_N),  # north (+h)
    1: (_DH_N, [-x for x in _DL_N]),  # east (+l)
    2: ([0, 1, -1, 0, 1, 2, -2, -1, 0, 1, 2, 3], [-x for x in _DH_N]),  # south (-h)
    3: ([-x for x in _DH_N], _DL_N),  # west (-l)
}
SLOT_BAND = np.array([0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 2, 2])  # band = row - 1


def fov_offsets(d: int) -> tuple[np.ndarray, np.ndarray]:
    """(dl, dh) offsets of the 12 slots for direction d in {0: N, 1: E, 2: S, 3: W}."""
    dl, dh = _FOV[d]
    return np.array(dl), np.array(dh)


class ActionTable(NamedTuple):
    """Static description of a policy's candidate actions (A actions, Q slots each).

    cells: int32 (A, Q)   sensed cell per slot; invalid slots hold M (a dummy cell).
    band:  int32 (A, Q)   depth band per slot (0..N_BANDS-1).
    valid: bool  (A, Q)   slot inside the grid and visible.
    any_valid: bool (A,)  at least one valid slot; invalid actions are never chosen.
    pos:   int32 (A,)     cell the agent stands on for this action.
    """

    cells: np.ndarray
    band: np.ndarray
    valid: np.ndarray
    any_valid: np.ndarray
    pos: np.ndarray


class Grid(NamedTuple):
    """Static grid description. `xy` (M, 2) holds cell-centre coordinates in metres."""

    n1: int  # columns (index l)
    n2: int  # rows (index h)
    cell_size: float
    xy: np.ndarray  # float (M, 2): (x = l * cell_size, y = h * cell_size)

    @property
    def M(self) -> int:
        return self.n1 * self.n2


def make_grid(n1: int, n2: int, cell_size: float = 1.0) -> Grid:
    h, l = np.divmod(np.arange(n1 * n2), n1)
    xy = np.stack([l, h], axis=-1).astype(np.float64) * cell_size
    return Grid(n1=n1, n2=n2, cell_size=float(cell_size), xy=xy)


def fov_table(grid: Grid, visibility: np.ndarray | None = None) -> ActionTable:
    """The 4*M pyramid field-of-view actions, a = (h*n1 + l)*4 + d.

    visibility: optional bool (M, M) matrix vis[p, c] (observer cell p sees cell c);
    a slot is valid iff its cell is inside the grid and visible from the action's cell.
    """
    n1, n2, M = grid.n1, grid.n2, grid.M
    p = np.arange(M)
    h, l = np.divmod(p, n1)
    cells = np.empty((M, 4, Q), np.int64)
    valid = np.empty((M, 4, Q), bool)
    for d in range(4):
        dl, dh = fov_offsets(d)
        hh = h[:, None] + dh[None, :]
        ll = l[:, None] + dl[None, :]
        inside = (hh >= 0) & (hh < n2) & (ll >= 0) & (ll < n1)
        c = np.where(inside, hh * n1 + ll, M)
        if visibility is not None:
            vis = np.asarray(visibility, bool)
            inside &= vis[p[:, None], np.minimum(c, M - 1)]
            c = np.where(inside, c, M)
        cells[:, d], valid[:, d] = c, inside
    cells = cells.reshape(4 * M, Q).astype(np.int32)
    valid = valid.reshape(4 * M, Q)
    band = np.broadcast_to(SLOT_BAND, (4 * M, Q)).astype(np.int32)
    pos = np.repeat(p, 4).astype(np.int32)
    return ActionTable(cells, band, valid, valid.any(axis=1), pos)


def point_table(grid: Grid) -> ActionTable:
    """M point-sensing actions: action m senses cell m alone at band 0 from cell m."""
    M = grid.M
    cells = np.full((M, Q), M, np.int32)
    cells[:, 0] = np.arange(M)
    valid = np.zeros((M, Q), bool)
    valid[:, 0] = True
    band = np.zeros((M, Q), np.int32)
    return ActionTable(cells, band, valid, valid.any(axis=1), np.arange(M, dtype=np.int32))


def sample_signal(key: jax.Array, M: int, k, mu_s) -> jax.Array:
    """k-sparse signal (M,): exactly k cells, uniform without replacement, hold mu_s.

    k may be traced (a sweep over k reuses one compile): the k cells are those with
    the k smallest of M iid uniforms, ties to the lower index (the first k of a stable
    sort). Found without a sort (XLA CPU sorts slowly, about 1 ms at M = 4096): a
    bisection on the uniforms' bit patterns (order-preserving for u >= 0) for the k-th
    smallest value t, then every cell below t and the first cells equal to t.
    """
    u = jax.random.uniform(key, (M,))
    return jnp.where(_k_smallest(u, k), mu_s, 0.0).astype(jnp.result_type(float))


def _k_smallest(u, k):
    """bool (M,): the k smallest of u >= 0 (ties to the lower index), by `sample_signal`'s
    bisection on the bit patterns."""
    itype = jnp.int64 if u.dtype == jnp.float64 else jnp.int32
    bits = jax.lax.bitcast_convert_type(u, itype)
    k = jnp.asarray(k, jnp.int32)

    def halve(_, lo_hi):  # invariant: count(bits <= hi) >= k; lo is below the answer
        lo, hi = lo_hi
        mid = lo + (hi - lo) // 2
        enough = jnp.sum(bits <= mid, dtype=jnp.int32) >= k
        return jnp.where(enough, lo, mid), jnp.where(enough, mid, hi)

    lo, t = jax.lax.fori_loop(0, 8 * u.dtype.itemsize, halve, (itype(-1), jnp.max(bits)))
    below = bits < t
    tie = bits == t
    need = k - jnp.sum(below, dtype=jnp.int32)
    return below | (tie & (jnp.cumsum(tie, dtype=jnp.int32) <= need))


STEALTHY_SHARE = 0.4  # stealthy targets: among this share of the most concealed cells
STEALTHY_FLOOR = 0.01  # weights 1 / max(mean visibility, this)


def stealthy_weights(fraction: np.ndarray) -> np.ndarray:
    """float64 (M,) model §13's stealthy placement weights of a visibility fraction
    frac[p, c]: mean visibility m_c = mean over p of frac[p, c] (concealment 1 - m_c);
    the ceil(0.4 M) most concealed cells (ties: lower index) get 1 / max(m_c, 0.01),
    every other cell 0."""
    frac = np.asarray(fraction, np.float64)
    M = frac.shape[0]
    mean_vis = frac.mean(axis=0)
    n = int(np.ceil(STEALTHY_SHARE * M))
    cand = np.argsort(mean_vis, kind="stable")[:n]  # least visible first
    w = np.zeros(M)
    w[cand] = 1.0 / np.maximum(mean_vis[cand], STEALTHY_FLOOR)
    return w


def sample_weighted(key: jax.Array, weights, k, mu_s) -> jax.Array:
    """k-sparse signal (M,) with k distinct cells drawn without replacement, each draw
    with probability proportional to `weights` among the cells not yet drawn
    (successive sampling), cells of weight 0 never (k must not exceed their number):
    the k smallest of E_m / w_m, E_m iid Exponential(1) (the exponential race)."""
    w = jnp.asarray(weights, jnp.result_type(float))
    u = jax.random.uniform(key, w.shape)
    z = jnp.where(w > 0, -jnp.log1p(-u) / jnp.where(w > 0, w, 1.0), jnp.inf)
    pick = _k_smallest(z, jnp.asarray(k, jnp.int32))
    return jnp.where(pick, mu_s, 0.0).astype(jnp.result_type(float))


def observe(
    key: jax.Array,
    beta: jax.Array,
    cells: jax.Array,
    valid: jax.Array,
    var: jax.Array,
    mu_s,
    one_sided: bool = True,
) -> jax.Array:
    """Readings y (Q,) of one action. Invalid slots read 0 (they carry no weight).

    one_sided: y = clip(beta_c + e, 0, mu_s), e = +|n| where beta_c = 0 and -|n| where
    beta_c > 0, n ~ N(0, var): a detector's confidence falls short of the truth.
    Otherwise plain Gaussian y = beta_c + n, unclipped. A bool, or a traced bool ()
    (both models from the same n, one selected: the arrays of either static model).
    """
    b = jnp.append(beta, 0.0)[cells]
    n = jnp.sqrt(var) * jax.random.normal(key, cells.shape, dtype=b.dtype)
    if one_sided is False:
        y = b + n
    else:
        y = jnp.clip(b + jnp.where(b > 0, -1.0, 1.0) * jnp.abs(n), 0.0, mu_s)
        if one_sided is not True:  # traced (`noise_one_sided`): the same arrays, selected
            y = jnp.where(one_sided, y, b + n)
    return jnp.where(valid, y, 0.0)


def noise_one_sided(static, params):
    """The noise model a program simulates: the spec's `one_sided` (a Python bool: one
    program per model), or where the spec leaves it None (a program `batch.plan` forms
    for cells of both models) each cell's traced `params.one_sided`."""
    return params.one_sided if static is None else static
