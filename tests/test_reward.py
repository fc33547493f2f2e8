"""Tests for nats_jax/reward.py: the exact expected posterior error L(a) of NATS (model §4),
its band-table / view-sum evaluation and the action choice."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nats_jax import reward, world

N1, N2 = 6, 5  # small grid: M = 30, A = 120
M = N1 * N2
BAND_VAR = np.array([0.05, 0.2, 0.45])  # sigma2 * (1, 4, 9) with sigma2 = 0.05
N_MC = 100_000  # Monte-Carlo draws per action


def _diag_state(seed=0):
    """Fixed gamma, statistics (prec, hy) and a binary Thompson sample beta_t on M cells."""
    rng = np.random.default_rng(seed)
    gamma = rng.uniform(0.05, 1.0, M)
    prec = np.where(rng.random(M) < 0.5, 0.0, rng.choice(1.0 / BAND_VAR, M))
    hy = prec * rng.uniform(-0.2, 1.0, M)
    beta_t = np.zeros(M)
    beta_t[rng.choice(M, 3, replace=False)] = 1.0
    return beta_t, prec, hy, gamma


def _table(visibility=None):
    return world.fov_table(world.make_grid(N1, N2), visibility=visibility)


# Hand-picked actions on the 6x5 grid: partial views near corners/edges, a full-ish
# interior view and one action with no valid slot at all (top-right corner facing N).
ACTIONS = [0, 61, 71, 102, 4 * 7 + 0, (4 * N1 + 5) * 4 + 0]


# ---------------------------------------------------------------- diagonal L(a)


def _mc_diag(rng, beta_t, prec, hy, gamma, c, s, n):
    """Monte-Carlo squared error of the updated mean with Gamma fixed (independent code).

    y_q ~ N(beta_t[c_q], s_q); mu'_m = (hy_m + sum_{q: c_q = m} y_q/s_q)
    / (1/gamma_m + prec_m + sum_{q: c_q = m} 1/s_q).
    """
    y = beta_t[c] + np.sqrt(s) * rng.normal(size=(n, len(c)))
    num = np.tile(hy, (n, 1))
    den = 1.0 / gamma + prec
    den = den.copy()
    for q in range(len(c)):
        num[:, c[q]] += y[:, q] / s[q]
        den[c[q]] += 1.0 / s[q]
    mu1 = num / den
    return np.sum((beta_t - mu1) ** 2, axis=1)


def test_expected_mse_diag_matches_monte_carlo():
    beta_t, prec, hy, gamma = _diag_state(0)
    t = _table()
    var = BAND_VAR[t.band]
    L = np.asarray(
        reward.expected_mse_diag(beta_t, prec, hy, gamma, t.cells, t.valid, var), np.float64
    )
    assert L.shape == (4 * M,)
    cur = float(reward.current_error(beta_t, prec, hy, gamma))
    np.testing.assert_allclose(cur, np.sum((beta_t - hy / (1 / gamma + prec)) ** 2), rtol=1e-5)
    rng = np.random.default_rng(1)
    P = 1.0 / gamma + prec

    def trace_diag(a):  # sum over the view of Var(mu'_c) = (1/s)/(P_c + 1/s)^2
        v = t.valid[a]
        w = 1.0 / BAND_VAR[t.band[a][v]]
        return np.sum(w / (P[t.cells[a][v]] + w) ** 2)

    for a in ACTIONS:
        v = t.valid[a]
        c = t.cells[a][v]
        s = BAND_VAR[t.band[a][v]]
        err = _mc_diag(rng, beta_t, prec, hy, gamma, c, s, N_MC)
        se = err.std() / np.sqrt(N_MC)
        # Tolerance: 6 Monte-Carlo standard errors plus float32 slack 1e-5 * L.
        assert abs(err.mean() - L[a]) < 6 * se + 1e-5 * L[a], (a, err.mean(), L[a], se)
        if v.any():
            # The test has teeth: the action's effect |L - cur| and the variance term
            # trace(Cov mu') are each several tolerances wide.
            assert abs(cur - L[a]) > 3 * 6 * se, (a, cur, L[a], se)
            assert trace_diag(a) > 5 * 6 * se, (a, trace_diag(a), se)
        else:
            assert L[a] == pytest.approx(cur, rel=1e-6)


def test_expected_mse_diag_per_slot_variances():
    """Any per-slot variances (not only band variances) follow the same exact formula."""
    beta_t, prec, hy, gamma = _diag_state(2)
    rng = np.random.default_rng(3)
    cells = np.array([[3, 9, 15, 21, M, M], [0, 1, 2, 28, 29, 14]], np.int32)
    valid = cells < M
    var = rng.uniform(0.01, 2.0, cells.shape)
    L = np.asarray(reward.expected_mse_diag(beta_t, prec, hy, gamma, cells, valid, var), np.float64)
    for a in range(2):
        c, s = cells[a][valid[a]], var[a][valid[a]]
        err = _mc_diag(rng, beta_t, prec, hy, gamma, c, s, N_MC)
        se = err.std() / np.sqrt(N_MC)
        assert abs(err.mean() - L[a]) < 6 * se + 1e-5 * L[a], (a, err.mean(), L[a], se)


# ---------------------------------------------------------------- dense L(a)


def _one_hot_X(t):
    A, Q = t.cells.shape
    X = np.zeros((A, Q, M))
    a_idx, q_idx = np.nonzero(t.valid)
    X[a_idx, q_idx, t.cells[a_idx, q_idx]] = 1.0
    return X


@pytest.mark.parametrize("occluded", [False, True])
def test_expected_mse_dense_equals_diag_on_one_hot(x64, occluded):
    beta_t, prec, hy, gamma = _diag_state(4)
    vis = np.random.default_rng(5).random((M, M)) < 0.6 if occluded else None
    t = _table(vis)
    P = 1.0 / gamma + prec
    mu, cov = hy / P, np.diag(1.0 / P)
    var = BAND_VAR[t.band]
    # Invalid slots get a nonsense variance: a zero row must ignore it.
    var = np.where(t.valid, var, -3.0)
    X = _one_hot_X(t)
    Ld = np.asarray(reward.expected_mse_diag(beta_t, prec, hy, gamma, t.cells, t.valid, var))
    Lf = np.asarray(reward.expected_mse_dense(beta_t, mu, cov, X, var))
    assert Lf.dtype == np.float64
    # float64, two exact formulas for the same quantity: rtol 1e-9.
    np.testing.assert_allclose(Lf, Ld, rtol=1e-9)
    assert np.all(np.isfinite(Lf))
    assert np.ptp(Ld) > 0.1  # actions really differ


def test_expected_mse_dense_matches_monte_carlo(x64):
    rng = np.random.default_rng(6)
    Md, Qd = 8, 3
    X0 = rng.normal(size=(6, Md))
    gamma = rng.uniform(0.3, 1.5, Md)
    Lam = np.diag(1.0 / gamma) + X0.T @ X0 / 0.3  # current posterior precision, Gamma fixed
    cov = np.linalg.inv(Lam)
    mu = cov @ (X0.T @ rng.normal(size=6) / 0.3)
    beta_t = np.zeros(Md)
    beta_t[[2, 6]] = 1.0
    X = rng.normal(size=(4, Qd, Md))
    X[1, 2] = 0.0  # one zero (invalid) row
    X[3] = 0.0  # an action with no information at all
    var = rng.uniform(0.05, 0.5, (4, Qd))
    L = np.asarray(reward.expected_mse_dense(beta_t, mu, cov, X, var))
    for a in range(4):
        keep = np.any(X[a] != 0, axis=1)
        Xa, s = X[a][keep], var[a][keep]
        Lam1 = Lam + Xa.T @ (Xa / s[:, None])
        cov1 = np.linalg.inv(Lam1)
        y = Xa @ beta_t + np.sqrt(s) * rng.normal(size=(N_MC, len(s)))
        mu1 = (Lam @ mu + (y / s) @ Xa) @ cov1.T  # (N, Md) updated posterior means
        err = np.sum((beta_t - mu1) ** 2, axis=1)
        if not keep.any():
            np.testing.assert_allclose(L[a], np.sum((beta_t - mu) ** 2), rtol=1e-10)
            continue
        se = err.std() / np.sqrt(N_MC)
        # Tolerance: 6 Monte-Carlo standard errors.
        assert abs(err.mean() - L[a]) < 6 * se, (a, err.mean(), L[a], se)
        # Teeth: the action's effect and trace(Cov mu') = trace(V' X^T S^-1 X V') are
        # each several tolerances wide.
        assert abs(np.sum((beta_t - mu) ** 2) - L[a]) > 3 * 6 * se
        assert np.trace(cov1 @ Xa.T @ (Xa / s[:, None]) @ cov1) > 5 * 6 * se


# ---------------------------------------------------------------- band table + view sum


def test_delta_table_formula():
    beta_t, prec, hy, gamma = _diag_state(7)
    D = np.asarray(reward.delta_table(beta_t, prec, hy, gamma, jnp.asarray(BAND_VAR)), np.float64)
    assert D.shape == (M, 3)
    P = 1.0 / gamma + prec
    cur = (beta_t - hy / P) ** 2
    s = BAND_VAR[None, :]
    bt, h, Pm = beta_t[:, None], hy[:, None], P[:, None]
    exp = (bt - (h + bt / s) / (Pm + 1 / s)) ** 2 + (1 / s) / (Pm + 1 / s) ** 2 - cur[:, None]
    # float32 table vs float64 model §4 formula: atol 1e-5 (entries are O(1)).
    np.testing.assert_allclose(D, exp, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("occluded", [False, True])
def test_view_sum_equals_expected_mse_diag(occluded):
    vis = np.random.default_rng(8).random((M, M)) < 0.6 if occluded else None
    t = _table(vis)
    view_sum = reward.make_view_sum(t, world.make_grid(N1, N2), 3)
    band_var = jnp.asarray(BAND_VAR, jnp.float32)
    states = [_diag_state(s) for s in (9, 10, 11)]
    Ls = []
    for beta_t, prec, hy, gamma in states:
        args = [jnp.asarray(x, jnp.float32) for x in (beta_t, prec, hy, gamma)]
        delta = reward.delta_table(*args, band_var)
        cur = reward.current_error(*args)
        L_view = np.asarray(cur + view_sum(delta))
        L_diag = np.asarray(reward.expected_mse_diag(*args, t.cells, t.valid, band_var[t.band]))
        assert L_view.shape == (4 * M,)
        # float32, summation order differs: rtol 1e-5, atol 1e-5.
        np.testing.assert_allclose(L_view, L_diag, rtol=1e-5, atol=1e-5)
        # Actions without a valid slot score exactly the current error.
        np.testing.assert_allclose(L_view[~t.any_valid], float(cur), rtol=1e-6)
        Ls.append(L_view)
    # Under jit + vmap over trials the view sum gives the same bits.
    deltas = jnp.stack(
        [reward.delta_table(*[jnp.asarray(x, jnp.float32) for x in st], band_var) for st in states]
    )
    curs = jnp.stack(
        [reward.current_error(*[jnp.asarray(x, jnp.float32) for x in st]) for st in states]
    )
    Lv = np.asarray(jax.jit(jax.vmap(view_sum))(deltas) + curs[:, None])
    np.testing.assert_array_equal(Lv, np.stack(Ls))


def _np_view_sum(table, tab):
    """Reference: for each action, a direct float64 sum over its valid slots."""
    out = np.zeros(table.cells.shape[0])
    for a in range(table.cells.shape[0]):
        for q in range(table.cells.shape[1]):
            if table.valid[a, q]:
                out[a] += tab[table.cells[a, q], table.band[a, q]]
    return out


@pytest.mark.parametrize("n1,n2", [(7, 7), (9, 4), (1, 6), (5, 1), (3, 40), (40, 3)])
@pytest.mark.parametrize("occluded", [False, True])
def test_view_sum_equals_direct_sum_over_slots(n1, n2, occluded):
    """The stencil view sum equals a NumPy loop over every action's valid slots on random
    tables: square, non-square, 1-wide and 3 x 40 grids, with random occlusion masks
    (float32 sums of 12 O(1) terms against float64: atol 1e-5)."""
    rng = np.random.default_rng(n1 * 100 + n2 + occluded)
    grid = world.make_grid(n1, n2)
    vis = rng.random((grid.M, grid.M)) < 0.5 if occluded else None
    t = world.fov_table(grid, vis)
    for n_bands, table in ((3, t), (1, t._replace(band=np.zeros_like(t.band)))):
        view_sum = jax.jit(reward.make_view_sum(table, grid, n_bands))
        for _ in range(3):
            tab = rng.normal(size=(grid.M, n_bands)).astype(np.float32)
            got = np.asarray(view_sum(jnp.asarray(tab)))
            np.testing.assert_allclose(got, _np_view_sum(table, tab), rtol=0, atol=1e-5)
            assert np.all(got[~table.any_valid] == 0)


def test_view_sum_refuses_other_tables():
    """Only the pyramid stencil is summed this way; point sensing's table is refused."""
    grid = world.make_grid(4, 4)
    with pytest.raises(ValueError, match="pyramid"):
        reward.make_view_sum(world.point_table(grid), grid, 3)


def test_fixed_sum_and_argmax_first():
    """fixed_sum equals the float64 sum (float32, atol 1e-4) for odd and power-of-two
    lengths and gives the same bits for any batch shape; argmax_first is jnp.argmax
    (first maximum) including ties, -inf entries and lengths around the block size."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 127, 128, 129, 1000, 4096):
        x = rng.normal(size=(7, n)).astype(np.float32)
        got = np.asarray(reward.fixed_sum(jnp.asarray(x)))
        np.testing.assert_allclose(got, x.astype(np.float64).sum(-1), rtol=0, atol=1e-4)
        one = np.asarray(jax.jit(reward.fixed_sum)(jnp.asarray(x[2])))
        batched = np.asarray(jax.jit(jax.vmap(reward.fixed_sum))(jnp.asarray(x)))
        assert one == batched[2]
        ints = rng.integers(0, 3, size=(20, n)).astype(np.float32)
        ints[rng.random(ints.shape) < 0.2] = -np.inf
        am = np.asarray(jax.jit(jax.vmap(reward.argmax_first))(jnp.asarray(ints)))
        np.testing.assert_array_equal(am, np.argmax(ints, axis=-1))
    assert int(reward.argmax_first(jnp.full(300, -jnp.inf))) == 0


# ---------------------------------------------------------------- choose


def _np_choose(L, dist, valid, alpha, radius=np.inf):
    """Reference: argmax over valid of -L/mean_valid(L) - alpha*dist/mean_valid(dist),
    where "valid" narrows to the valid actions within radius when there are any."""
    L, dist, valid = (np.asarray(x, np.float64) for x in (L, dist, valid))
    valid = valid.astype(bool)
    if (valid & (dist <= radius)).any():
        valid = valid & (dist <= radius)
    score = -L / L[valid].mean()
    if alpha:
        score = score - alpha * dist / dist[valid].mean()
    return int(np.argmax(np.where(valid, score, -np.inf)))


def test_choose_only_valid():
    L = jnp.array([3.0, 0.1, 2.0, 0.5, 1.0])
    valid = jnp.array([True, False, True, False, True])
    dist = jnp.zeros(5)
    assert int(reward.choose(L, dist, valid, 0.0)) == 4  # best valid, not the global 1
    assert int(reward.choose(L, dist, jnp.ones(5, bool), 0.0)) == 1


def test_choose_ties_lowest_index():
    L = jnp.array([2.0, 1.0, 3.0, 1.0, 1.0])
    dist = jnp.array([0.0, 1.0, 2.0, 1.0, 1.0])
    assert int(reward.choose(L, dist, jnp.ones(5, bool), 0.0)) == 1
    dist = jnp.array([1.0, 1.0, 2.0, 1.0, 1.0])
    assert int(reward.choose(L, dist, jnp.ones(5, bool), 0.7)) == 1  # ties in both terms
    valid = jnp.array([True, False, True, True, True])
    assert int(reward.choose(L, dist, valid, 0.0)) == 3
    # All equal -> the lowest valid index.
    assert int(reward.choose(jnp.ones(5), dist, valid, 0.0)) == 0


def test_choose_alpha_zero_ignores_distance():
    L = jnp.array([1.0, 1.1, 3.0])
    dist = jnp.array([1e6, 1.0, 0.0])
    assert int(reward.choose(L, dist, jnp.ones(3, bool), 0.0)) == 0
    # The same case with alpha > 0 moves away from the far action (formula by hand:
    # mean L = 1.7, mean dist = 11/3; scores -1.952, -0.783, -1.765 -> action 1).
    dist2 = jnp.array([10.0, 1.0, 0.0])
    assert int(reward.choose(L, dist2, jnp.ones(3, bool), 0.5)) == 1
    assert int(reward.choose(L, dist2, jnp.ones(3, bool), 0.0)) == 0


def test_choose_means_over_valid_only():
    # Valid means: mL = 1.5, md = 0.5 -> scores -0.667 - 2 = -2.667, -1.333 -> action 1.
    # Were the invalid action (L = 0, dist = 1000) included in the means, action 0 would win.
    L = jnp.array([1.0, 2.0, 0.0])
    dist = jnp.array([1.0, 0.0, 1000.0])
    valid = jnp.array([True, True, False])
    assert _np_choose(L, dist, valid, 1.0) == 1
    assert int(reward.choose(L, dist, valid, 1.0)) == 1


def test_choose_radius_limits_candidates_and_means():
    # Action 0: L 1 at 2 m, action 1: L 3 at 2.5 m, action 2: L 0.5 at 10 m.
    L = jnp.array([1.0, 3.0, 0.5])
    dist = jnp.array([2.0, 2.5, 10.0])
    valid = jnp.ones(3, bool)
    assert int(reward.choose(L, dist, valid, 0.0)) == 2  # unlimited: the best L anywhere
    assert int(reward.choose(L, dist, valid, 0.0, 5.0)) == 0  # within 5 m: action 0
    assert int(reward.choose(L, dist, valid, 0.0, 2.0)) == 0  # boundary is inside
    # Nothing within 1 m: every valid action stays a candidate.
    assert int(reward.choose(L, dist, valid, 0.0, 1.0)) == 2
    # The means are taken over the candidates. Action 0: L 1 at 0 m, action 1: L 0.5 at
    # 4 m, action 2 (outside 5 m): L 100 at 100 m; alpha 0.2. Action 1 wins when
    # 0.5/mL > 0.2 * 4/md: over the candidates mL = 0.75, md = 2 (0.667 > 0.4: action 1);
    # over all three mL = 33.8, md = 34.7 (0.0148 < 0.0231: action 0).
    L = jnp.array([1.0, 0.5, 100.0])
    dist = jnp.array([0.0, 4.0, 100.0])
    assert int(reward.choose(L, dist, valid, 0.2, 5.0)) == 1
    assert int(reward.choose(L, dist, valid, 0.2)) == 0
    assert _np_choose(L, dist, valid, 0.2, 5.0) == 1 and _np_choose(L, dist, valid, 0.2) == 0


def test_choose_matches_reference_random():
    rng = np.random.default_rng(12)
    f = jax.jit(reward.choose)  # alpha and radius traced: one compile for all values
    moved_by_alpha = moved_by_radius = 0
    for i in range(300):
        A = 40
        L = rng.uniform(0.1, 5.0, A)
        dist = rng.uniform(0.0, 20.0, A)
        valid = rng.random(A) < 0.7
        valid[rng.integers(A)] = True
        alpha = float(rng.choice([0.0, 0.1, 0.5, 1.0, 3.0]))
        radius = float(rng.choice([0.5, 3.0, 8.0, 15.0, np.inf, np.inf]))
        got = int(f(jnp.asarray(L), jnp.asarray(dist), jnp.asarray(valid), alpha, radius))
        assert got == _np_choose(L, dist, valid, alpha, radius), i
        assert valid[got]
        moved_by_alpha += _np_choose(L, dist, valid, alpha) != _np_choose(L, dist, valid, 0.0)
        moved_by_radius += got != _np_choose(L, dist, valid, alpha)
    assert moved_by_alpha > 20  # the travel term really changed many decisions
    assert moved_by_radius > 20  # and so did the radius


def test_choose_zero_distances_no_nan():
    L = jnp.array([2.0, 0.5, 1.0, 0.7])
    valid = jnp.array([True, True, True, False])
    # All distances 0 (agent cannot move or all candidates are at its cell): no 0/0.
    assert int(reward.choose(L, jnp.zeros(4), valid, 1.0)) == 1
    # Only the valid distances are 0; an invalid one is not.
    assert int(reward.choose(L, jnp.array([0.0, 0.0, 0.0, 5.0]), valid, 1.0)) == 1
    # All errors 0: the travel term decides (nearest valid action).
    got = reward.choose(jnp.zeros(4), jnp.array([3.0, 2.0, 1.0, 0.0]), valid, 1.0)
    assert int(got) == 2


# ---------------------------------------------------------------- reward.normalize


def _old_mean_score(L, dist, risk, cand, alpha, w_v):
    """The mean-normalised score as `choose_risk` evaluated it before `score` existed
    (times mean_c(L)): `score(..., "mean")` must give these bits."""
    n = jnp.maximum(jnp.sum(cand, dtype=jnp.int32), 1).astype(L.dtype)
    mL = reward.fixed_sum(jnp.where(cand, L, 0.0)) / n
    md = reward.fixed_sum(jnp.where(cand, dist, 0.0)) / n
    mr = reward.fixed_sum(jnp.where(cand, risk, 0.0)) / n
    scale = jnp.where(mL > 0, mL, 1.0)
    coef = alpha * scale / jnp.where(md > 0, md, 1.0)
    coef_r = w_v * scale / jnp.where(mr > 0, mr, 1.0)
    return -L - coef * dist, -L - coef * dist - coef_r * risk


def test_score_mean_is_the_old_evaluation_bit_for_bit():
    rng = np.random.default_rng(3)
    new = jax.jit(
        lambda L, d, r, c, a, w: (
            reward.score(L, c, ((a, d),)),
            reward.score(L, c, ((a, d), (w, r))),
        )
    )
    old = jax.jit(_old_mean_score)
    for _ in range(50):  # a few shapes (one compile each; odd and vector-sized), random values
        A = int(rng.choice([5, 64, 131, 299]))
        L, d, r = (jnp.asarray(rng.uniform(0, s, A), jnp.float32) for s in (3.0, 500.0, 40.0))
        c = jnp.asarray(rng.random(A) < 0.8)
        a, w = float(rng.choice([0.0, 0.1, 2.0])), float(rng.choice([0.0, 0.03, 1.0]))
        for got, want in zip(new(L, d, r, c, a, w), old(L, d, r, c, a, w), strict=True):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_normalize_ptp_by_hand_ties_constant_and_invalid():
    # candidates 0-3 (the invalid 4th value 100 must not enter the min or the max)
    x = jnp.array([3.0, 1.0, 1.0, 5.0, 100.0])
    cand = jnp.array([True, True, True, True, False])
    got = np.asarray(reward.normalize_ptp(x, cand))
    np.testing.assert_allclose(got[:4], [0.5, 0.0, 0.0, 1.0])  # ties stay ties at 0
    # a constant term over the candidates is left as is (the STAR code's normalize_ptp)
    c = jnp.array([2.0, 2.0, 2.0, 7.0])
    np.testing.assert_array_equal(
        np.asarray(reward.normalize_ptp(c, jnp.array([True, True, True, False])))[:3], 2.0
    )
    # no candidate at all: no NaN
    assert np.isfinite(np.asarray(reward.normalize_ptp(x, jnp.zeros(5, bool)))).all()


def test_choose_ptp_by_hand_where_mean_disagrees():
    """The expected error varies little over the candidates: with mean normalisation
    travel decides (scores -0.980 - 0.2, -1 - 0.1, -1.0196 - 0: action 2); with ptp both
    terms span [0, 1] (n(L) = 0, 0.5, 1; n(d) = 1, 0.5, 0; alpha 0.1: scores -0.1,
    -0.55, -1: action 0)."""
    L = jnp.array([1.00, 1.02, 1.04])
    dist = jnp.array([10.0, 5.0, 0.0])
    ok = jnp.ones(3, bool)
    assert _np_choose(L, dist, ok, 0.1) == 2
    assert int(reward.choose(L, dist, ok, 0.1)) == 2
    assert int(reward.choose(L, dist, ok, 0.1, normalize="ptp")) == 0
    # an invalid action with a huge error would squash n(L) to ~0 if it counted
    # (scores -0.1, -0.05, -0.0004: action 2); ignored, action 0 stays
    L4, d4 = jnp.array([1.00, 1.02, 1.04, 100.0]), jnp.array([10.0, 5.0, 0.0, 0.0])
    v4 = jnp.array([True, True, True, False])
    assert int(reward.choose(L4, d4, v4, 0.1, normalize="ptp")) == 0
    # ties in both terms go to the lowest index: n(L) = 0, 0, 1, n(d) = 1, 1, 0
    Lt, dt = jnp.array([1.0, 1.0, 2.0]), jnp.array([3.0, 3.0, 0.0])
    assert int(reward.choose(Lt, dt, ok, 0.5, normalize="ptp")) == 0
    assert int(reward.choose(Lt, dt, ok, 1.5, normalize="ptp")) == 2  # -1.5 < -1
    # a constant distance over the candidates: the expected error alone decides
    Lc = jnp.array([1.3, 0.2, 0.9])
    assert int(reward.choose(Lc, jnp.full(3, 4.0), ok, 5.0, normalize="ptp")) == 1
    # the radius narrows the candidates the range is taken over: within 6 m actions 1
    # and 2 (n(L) = 0, 1; n(d) = 1, 0; alpha 0.1: -0.1 against -1: action 1)
    assert int(reward.choose(L, dist, ok, 0.1, 6.0, normalize="ptp")) == 1
    # no travel term: argmin L, through choose_travel's shortcut or not
    got = reward.choose_travel(L, lambda: dist, ok, 0.0, jnp.inf, "ptp")
    assert int(got) == 0 == int(reward.choose(L, dist, ok, 0.0, normalize="ptp"))


def test_choose_risk_ptp_by_hand():
    """n(L) = 0, 0.5, 1 and n(risk) = 1, 0.5, 0: w_v = 0.5 scores -0.5, -0.75, -1
    (action 0), w_v = 2 scores -2, -1.5, -1 (action 2); with mean normalisation w_v =
    0.5 already gives action 2 (-0.990 - 0.833, -1 - 0.5, -1.0099 - 0.167)."""
    L, dist = jnp.array([1.0, 1.01, 1.02]), jnp.zeros(3)
    risk, ok = jnp.array([5.0, 3.0, 1.0]), jnp.ones(3, bool)
    ptp = lambda w: int(reward.choose_risk(L, dist, risk, ok, 0.0, jnp.inf, w, "ptp"))  # noqa
    assert ptp(0.5) == 0 and ptp(2.0) == 2 and ptp(0.0) == 0
    assert int(reward.choose_risk(L, dist, risk, ok, 0.0, jnp.inf, 0.5)) == 2
    with pytest.raises(ValueError, match="normalize"):
        reward.score(L, ok, (), "range")


# ---------------------------------------------------------------- STAR's threat levels


def _folded_np(mu, var):
    from math import erf, exp, pi, sqrt

    sd = sqrt(var)
    phi = 0.5 * (1 + erf(-mu / sd / sqrt(2)))  # Phi(-mu / sd)
    return sd * sqrt(2 / pi) * exp(-(mu**2) / (2 * var)) + mu * (1 - 2 * phi)


def test_folded_normal_mean_matches_monte_carlo():
    """E|b|, b ~ N(mu, var), against 400,000 draws: within 4.5 standard errors of the
    draws' mean (and the closed form by hand in float64 to 1e-5)."""
    rng = np.random.default_rng(7)
    cases = [(0.0, 1.0), (0.8, 0.04), (-0.1, 0.01), (0.3, 0.5), (-2.0, 0.7), (1e-3, 1e-4)]
    mu = jnp.array([c[0] for c in cases])
    var = jnp.array([c[1] for c in cases])
    got = np.asarray(reward.folded_normal_mean(mu, var))
    for g, (m, v) in zip(got, cases, strict=True):
        draws = np.abs(rng.normal(m, np.sqrt(v), 400_000))
        se = draws.std() / np.sqrt(draws.size)
        assert abs(g - draws.mean()) <= 4.5 * se, (m, v, g, draws.mean(), se)
        assert abs(g - _folded_np(m, v)) <= 1e-5 * max(1.0, abs(g)), (m, v)
    assert abs(got[0] - np.sqrt(2 / np.pi)) < 1e-6  # E|N(0, 1)| = sqrt(2/pi)


def test_threat_level_clips_prior_for_unread_and_pruned_cells():
    mu = jnp.array([0.8, 0.0, 0.0, -0.1, 3.0, 0.0])
    var = jnp.array([0.04, 0.5, 0.5, 0.01, 0.01, 1e-6])
    read = jnp.array([True, True, False, True, True, True])
    q = np.asarray(reward.threat_level(mu, var, read, jnp.float32(0.05)))
    # read, mu != 0: E|beta| clipped to [0, 1]; 0.1 sqrt(2/pi) e^-0.5 + 0.1 (2 Phi(1) - 1)
    np.testing.assert_allclose(q[0], _folded_np(0.8, 0.04), rtol=1e-5)
    np.testing.assert_allclose(q[3], 0.0484 + 0.0683, atol=2e-4)
    assert q[4] == 1.0  # E|beta| = 3 clipped to 1
    # mu = 0 (pruned): E|beta| = sqrt(0.5 * 2 / pi) = 0.564 capped at the prior; a sure
    # zero (var 1e-6: 0.0008) stays below it
    assert q[1] == np.float32(0.05)
    np.testing.assert_allclose(q[5], 1e-3 * np.sqrt(2 / np.pi), rtol=1e-4)
    assert q[2] == np.float32(0.05)  # never read: the prior
    q2 = np.asarray(reward.threat_level(mu, var, read, jnp.float32(0.2)))
    assert q2[1] == np.float32(0.2) and q2[2] == np.float32(0.2)
    np.testing.assert_array_equal(q2[[0, 3, 4, 5]], q[[0, 3, 4, 5]])
