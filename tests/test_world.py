"""Tests for nats_jax/world.py: action geometry, point table, signal and sensor (model §2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nats_jax import world

# model §2 offsets, written out literally (deliberately not derived with world.fov_offsets).
# (dl, dh) per direction d in {0: N (+h), 1: E (+l), 2: S (-h), 3: W (-l)}.
MODEL_OFFSETS = {
    0: ([-1, 0, -2, -1, 0, 1, -3, -2, -1, 0, 1, 2], [1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3]),
    1: ([1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3], [1, 0, 2, 1, 0, -1, 3, 2, 1, 0, -1, -2]),
    2: ([0, 1, -1, 0, 1, 2, -2, -1, 0, 1, 2, 3], [-1, -1, -2, -2, -2, -2, -3, -3, -3, -3, -3, -3]),
    3: (
        [-1, -1, -2, -2, -2, -2, -3, -3, -3, -3, -3, -3],
        [-1, 0, -2, -1, 0, 1, -3, -2, -1, 0, 1, 2],
    ),
}
ROW_SLOTS = [slice(0, 2), slice(2, 6), slice(6, 12)]  # slots of rows 1, 2, 3


def _expected_cells_by_row(n1, n2, h, l, d):
    """Per FOV row, the set of in-grid cell indices the model §2 offsets give from (h, l)."""
    dl, dh = MODEL_OFFSETS[d]
    rows = []
    for sl in ROW_SLOTS:
        cells = set()
        for x, y in zip(dl[sl], dh[sl]):
            hh, ll = h + y, l + x
            if 0 <= hh < n2 and 0 <= ll < n1:
                cells.add(hh * n1 + ll)
        rows.append(cells)
    return rows


# ---------------------------------------------------------------- geometry


@pytest.mark.parametrize("n1,n2", [(16, 16), (12, 10), (5, 3), (6, 5), (3, 7)])
def test_fov_table_shapes_and_valid_count(n1, n2):
    grid = world.make_grid(n1, n2)
    M = grid.M
    t = world.fov_table(grid)
    A = 4 * M
    assert t.cells.shape == (A, world.Q) and t.valid.shape == (A, world.Q)
    assert t.band.shape == (A, world.Q) and t.pos.shape == (A,) and t.any_valid.shape == (A,)
    assert world.Q == 12
    # On an empty grid an action is invalid iff the agent's edge faces outward:
    # n1 (top row facing N) + n2 (east column facing E) + n1 + n2.
    assert int(t.any_valid.sum()) == 4 * M - 2 * (n1 + n2)
    np.testing.assert_array_equal(t.any_valid, t.valid.any(axis=1))


@pytest.mark.parametrize("n1,n2", [(6, 5), (5, 3)])
def test_fov_table_matches_design_offsets_everywhere(n1, n2):
    """Every action a = (h*n1 + l)*4 + d: pos, per-row cell sets from the literal offsets,
    and slot by slot the exact order model §2 lists (which noise draw goes with which cell)."""
    grid = world.make_grid(n1, n2)
    M = grid.M
    t = world.fov_table(grid)
    for h in range(n2):
        for l in range(n1):
            for d in range(4):
                a = (h * n1 + l) * 4 + d
                assert t.pos[a] == h * n1 + l
                exp_rows = _expected_cells_by_row(n1, n2, h, l, d)
                for sl, exp in zip(ROW_SLOTS, exp_rows):
                    c, v = t.cells[a, sl], t.valid[a, sl]
                    assert set(c[v].tolist()) == exp, (h, l, d)
                    assert len(c[v]) == len(exp)  # no duplicated cells
                    assert np.all(c[~v] == M)  # invalid slots point at the dummy cell
                dl, dh = MODEL_OFFSETS[d]
                for q in range(world.Q):
                    hh, ll = h + dh[q], l + dl[q]
                    inside = 0 <= hh < n2 and 0 <= ll < n1
                    assert t.valid[a, q] == inside
                    assert t.cells[a, q] == (hh * n1 + ll if inside else M), (h, l, d, q)


def test_fov_table_hand_checked_actions():
    """A few actions on a 6 (cols) x 5 (rows) grid, expected cells fully hand-written."""
    n1, n2 = 6, 5
    M = 30
    t = world.fov_table(world.make_grid(n1, n2))

    def row_sets(a):
        return [set(t.cells[a, sl][t.valid[a, sl]].tolist()) for sl in ROW_SLOTS]

    # Corner (h=0, l=0) facing north: row 1 -> cell (1,0)=6; row 2 -> (2,0),(2,1)=12,13;
    # row 3 -> (3,0),(3,1),(3,2) = 18,19,20.
    a = (0 * n1 + 0) * 4 + 0
    assert a == 0
    assert row_sets(a) == [{6}, {12, 13}, {18, 19, 20}]
    np.testing.assert_array_equal(t.cells[a], [M, 6, M, M, 12, 13, M, M, M, 18, 19, 20])

    # Centre (h=2, l=3) = cell 15 facing east (+l): row 1: (3,4),(2,4) = 22,16;
    # row 2: dh 2..-1 at l=5: (4,5),(3,5),(2,5),(1,5) = 29,23,17,11; row 3: l=6 out of grid.
    a = (2 * n1 + 3) * 4 + 1
    assert a == 61
    assert row_sets(a) == [{22, 16}, {29, 23, 17, 11}, set()]
    np.testing.assert_array_equal(t.cells[a], [22, 16, 29, 23, 17, 11] + [M] * 6)

    # (h=4, l=1) = cell 25 facing south (-h): row 1: (3,1),(3,2) = 19,20;
    # row 2: (2,0),(2,1),(2,2),(2,3) = 12,13,14,15; row 3: (1,-1) out, (1,0..4) = 6..10.
    a = (4 * n1 + 1) * 4 + 2
    assert a == 102
    assert row_sets(a) == [{19, 20}, {12, 13, 14, 15}, {6, 7, 8, 9, 10}]

    # (h=2, l=5) = cell 17 facing west (-l): row 1: (1,4),(2,4) = 10,16;
    # row 2: (0,3),(1,3),(2,3),(3,3) = 3,9,15,21; row 3: (-1,2) out, (0..4, 2) = 2,8,14,20,26.
    a = (2 * n1 + 5) * 4 + 3
    assert a == 71
    assert row_sets(a) == [{10, 16}, {3, 9, 15, 21}, {2, 8, 14, 20, 26}]

    # Top-right corner (h=4, l=5) facing north or east sees nothing.
    for d in (0, 1):
        a = (4 * n1 + 5) * 4 + d
        assert not t.any_valid[a]
        assert np.all(t.cells[a] == M) and not t.valid[a].any()


def test_fov_band_per_slot():
    t = world.fov_table(world.make_grid(5, 4))
    exp = np.array([0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 2, 2])  # rows 1, 2, 3 -> bands 0, 1, 2
    assert t.band.dtype.kind == "i"
    np.testing.assert_array_equal(t.band, np.broadcast_to(exp, t.band.shape))


def test_fov_table_visibility_masks_slots():
    n1, n2 = 6, 5
    grid = world.make_grid(n1, n2)
    M = grid.M
    base = world.fov_table(grid)
    rng = np.random.default_rng(0)
    vis = rng.random((M, M)) < 0.5  # asymmetric: catches an observer/target transposition
    t = world.fov_table(grid, visibility=vis)
    # Validity = inside-grid validity AND vis[pos(a), cell].
    exp_valid = base.valid & vis[base.pos[:, None], np.minimum(base.cells, M - 1)]
    np.testing.assert_array_equal(t.valid, exp_valid)
    np.testing.assert_array_equal(t.cells, np.where(exp_valid, base.cells, M))
    np.testing.assert_array_equal(t.any_valid, exp_valid.any(axis=1))
    np.testing.assert_array_equal(t.pos, base.pos)
    np.testing.assert_array_equal(t.band, base.band)
    assert exp_valid.sum() < base.valid.sum()  # the mask removed something

    # Fully visible == no matrix; fully blind -> no valid action at all.
    full = world.fov_table(grid, visibility=np.ones((M, M), bool))
    np.testing.assert_array_equal(full.valid, base.valid)
    np.testing.assert_array_equal(full.cells, base.cells)
    blind = world.fov_table(grid, visibility=np.zeros((M, M), bool))
    assert not blind.any_valid.any()
    assert np.all(blind.cells == M)


def test_point_table():
    grid = world.make_grid(4, 3)
    M = grid.M
    t = world.point_table(grid)
    assert t.cells.shape == (M, world.Q)
    np.testing.assert_array_equal(t.cells[:, 0], np.arange(M))
    assert np.all(t.cells[:, 1:] == M)
    assert t.valid[:, 0].all() and not t.valid[:, 1:].any()
    assert t.any_valid.all()
    assert np.all(t.band == 0)
    np.testing.assert_array_equal(t.pos, np.arange(M))


def test_make_grid_coordinates():
    g = world.make_grid(4, 3, cell_size=2.5)
    assert g.M == 12 and g.n1 == 4 and g.n2 == 3
    # cell m = h*n1 + l at (x = l*cs, y = h*cs); m = 6 -> h=1, l=2.
    np.testing.assert_allclose(g.xy[6], [5.0, 2.5])
    np.testing.assert_allclose(g.xy[11], [7.5, 5.0])


# ---------------------------------------------------------------- sensor noise

N_KEYS = 20_000  # x Q = 12 slots -> 240,000 readings per statistic


def _readings(beta_c, s, mu_s=1.0, one_sided=True, seed=0):
    """N_KEYS x Q readings of a cell whose true value is beta_c, all slots valid, variance s."""
    beta = jnp.array([0.0, mu_s, 0.0])
    c = 0 if beta_c == 0 else 1
    cells = jnp.full((world.Q,), c, jnp.int32)
    valid = jnp.ones((world.Q,), bool)
    var = jnp.full((world.Q,), s)
    keys = jax.random.split(jax.random.PRNGKey(seed), N_KEYS)
    y = jax.vmap(lambda k: world.observe(k, beta, cells, valid, var, mu_s, one_sided))(keys)
    return np.asarray(y, np.float64).reshape(-1)


def _check_mean_var(y, mean, var):
    """Sample mean and variance within 6 standard errors of (mean, var)."""
    n = y.size
    se_mean = np.sqrt(var / n)
    assert abs(y.mean() - mean) < 6 * se_mean, (y.mean(), mean, se_mean)
    sq = (y - y.mean()) ** 2
    se_var = sq.std() / np.sqrt(n)  # SE of the sample variance, estimated from the data
    assert abs(y.var() - var) < 6 * se_var, (y.var(), var, se_var)


@pytest.mark.parametrize("s", [0.005, 0.02])
def test_one_sided_noise_zero_cell_is_half_normal(s):
    # P(|n| > mu_s = 1) = P(|z| > 1/sqrt(0.02) ~ 7) ~ 1e-12: clipping is negligible.
    y = _readings(0.0, s)
    assert np.all(y >= 0.0)
    assert np.all(y < 1.0)
    _check_mean_var(y, np.sqrt(2 * s / np.pi), s * (1 - 2 / np.pi))


@pytest.mark.parametrize("s", [0.005, 0.02])
def test_one_sided_noise_target_cell_is_mirrored_half_normal(s):
    mu_s = 1.0
    y = _readings(mu_s, s, mu_s=mu_s)
    assert np.all(y <= mu_s)
    assert np.all(y > 0.0)
    _check_mean_var(y, mu_s - np.sqrt(2 * s / np.pi), s * (1 - 2 / np.pi))


def test_one_sided_noise_target_with_other_mu_s():
    mu_s, s = 2.5, 0.01
    y = _readings(mu_s, s, mu_s=mu_s)
    assert np.all(y <= mu_s)
    _check_mean_var(y, mu_s - np.sqrt(2 * s / np.pi), s * (1 - 2 / np.pi))


def test_one_sided_noise_clips_when_s_large():
    mu_s, s = 1.0, 4.0
    # P(|n| >= mu_s) = 2 * (1 - Phi(0.5)) = 0.617075 (Phi(0.5) = 0.691462).
    p_clip = 2 * (1 - 0.6914624612740131)
    y0 = _readings(0.0, s, mu_s=mu_s, seed=1)
    assert y0.min() >= 0.0 and y0.max() == mu_s
    y1 = _readings(mu_s, s, mu_s=mu_s, seed=2)
    assert y1.max() <= mu_s and y1.min() == 0.0
    se = np.sqrt(p_clip * (1 - p_clip) / y0.size)  # binomial SE, tolerance 6 SE
    assert abs(np.mean(y0 == mu_s) - p_clip) < 6 * se
    assert abs(np.mean(y1 == 0.0) - p_clip) < 6 * se


@pytest.mark.parametrize("beta_c", [0.0, 1.0])
def test_gaussian_noise_is_plain(beta_c):
    s = 0.3
    y = _readings(beta_c, s, one_sided=False, seed=3)
    # Unclipped, two-sided: values below 0 and above mu_s both occur.
    assert y.min() < 0.0 and y.max() > 1.0
    _check_mean_var(y, beta_c, s)


def test_observe_invalid_slots_read_zero_and_cells_are_gathered():
    M = 5
    beta = jnp.array([0.0, 1.0, 0.0, 1.0, 0.0])
    cells = jnp.array([1, 3, 0, M, M, 2, 1, 3, 4, 0, 2, 4], jnp.int32)
    valid = cells < M
    valid = valid.at[5].set(False)  # an in-grid cell can still be masked (occlusion)
    var = jnp.full((world.Q,), 1e-10)  # essentially noiseless
    y = np.asarray(world.observe(jax.random.PRNGKey(0), beta, cells, valid, var, 1.0))
    exp = np.where(np.asarray(valid), np.append(np.asarray(beta), 0.0)[np.asarray(cells)], 0.0)
    np.testing.assert_allclose(y, exp, atol=1e-3)
    assert np.all(y[~np.asarray(valid)] == 0.0)


# ---------------------------------------------------------------- signal


@pytest.mark.parametrize("k", [0, 1, 5, 30])
def test_sample_signal_exact_k(k):
    M, mu_s = 30, 1.7
    keys = jax.random.split(jax.random.PRNGKey(4), 50)
    B = np.asarray(jax.vmap(lambda key: world.sample_signal(key, M, k, mu_s))(keys))
    assert B.shape == (50, M)
    assert np.all((B != 0).sum(axis=1) == k)
    np.testing.assert_allclose(B[B != 0], np.float32(mu_s))


def test_sample_signal_traced_k_one_compile():
    M = 12
    f = jax.jit(lambda key, k: world.sample_signal(key, M, k, 1.0))
    for k in (0, 1, 5, M):
        b = np.asarray(f(jax.random.PRNGKey(k), jnp.int32(k)))
        assert (b != 0).sum() == k and np.all(b[b != 0] == 1.0)


@pytest.mark.parametrize("k", [1, 5])
def test_sample_signal_uniform_inclusion(k):
    M, n = 30, 6000
    keys = jax.random.split(jax.random.PRNGKey(5), n)
    B = np.asarray(jax.vmap(lambda key: world.sample_signal(key, M, k, 1.0))(keys))
    freq = (B != 0).mean(axis=0)
    p = k / M
    se = np.sqrt(p * (1 - p) / n)  # binomial SE per cell; 6 SE over 30 cells
    assert np.all(np.abs(freq - p) < 6 * se), freq
    # Distinct keys give distinct supports (not one fixed support).
    assert len({tuple(np.flatnonzero(r)) for r in B[:50]}) > 10


@pytest.mark.parametrize("M", [1, 7, 256, 4096])
def test_sample_signal_is_the_first_k_of_a_stable_sort(M):
    """The bisection sampler picks exactly the cells a stable argsort of the same uniforms
    ranks below k (ties to the lower index), for every k from 0 to M in steps."""

    def ref(key, k):
        u = jax.random.uniform(key, (M,))
        return jnp.where(jnp.argsort(jnp.argsort(u, stable=True)) < k, 1.0, 0.0)

    keys = jax.random.split(jax.random.PRNGKey(M), 40)
    for k in sorted({0, 1, min(5, M), M // 2, M - 1, M} - {-1}):
        got = jax.jit(jax.vmap(lambda kk, k=k: world.sample_signal(kk, M, k, 1.0)))(keys)
        want = jax.vmap(ref, (0, None))(keys, k)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
        assert np.all(np.asarray(got).sum(-1) == k)
