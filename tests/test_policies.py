"""Tests for the model §5 baselines (nats_jax/policies/{rnd,point,ig,bints,rsi,nats_flat}.py).

Every policy runs through the simulator on a tiny cell and may only choose valid
actions; the closed forms (BinTS posterior and misclassification reward, RSI
information gain and declarations, IG scores) are checked against independent
NumPy float64 computations written from model §5, not from the modules.
"""

from __future__ import annotations

import math
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nats_jax.config import make_params
from nats_jax.policies import available, bints, make_policy, rsi
from nats_jax.runner import run_cell
from nats_jax.sensing import CellStats, load
from nats_jax.types import Policy, Spec, View
from nats_jax.world import fov_table, make_grid

NEW = ["rnd", "point", "ig", "bints", "rsi", "nats_flat"]
N1, N2, J = 6, 5, 2
M = N1 * N2
GRID = make_grid(N1, N2)
BAND_VAR = np.array([1.0, 4.0, 9.0]) * 0.005  # model §2 defaults
T_POINT = M + 6  # point runs past M to see the wrap
TRIALS = 3  # one batch size everywhere, so run_cell reuses compiled programs


def _spec(policy, T=12, **kw):
    return Spec(n1=N1, n2=N2, J=J, T=T, policy=policy, **kw)


def _policy(spec):
    """The policy of `spec` built on its sensor over GRID."""
    return make_policy(spec, load(spec, GRID))


def _boustrophedon_numpy(n1, n2):
    out = []
    for h in range(n2):
        cols = range(n1) if h % 2 == 0 else range(n1 - 1, -1, -1)
        out += [h * n1 + l for l in cols]
    return np.array(out)


def _random_stats(rng, n_read, band_var=BAND_VAR, k=3, mu_s=1.0):
    """Readings of random cells in random bands with one-sided world noise -> (prec, hy)
    float32 (M,) weighted with band_var, plus the true signal."""
    beta = np.zeros(M)
    beta[rng.choice(M, k, replace=False)] = mu_s
    c = rng.integers(0, M, n_read)
    s = band_var[rng.integers(0, len(band_var), n_read)]
    n = np.abs(rng.normal(0.0, np.sqrt(s)))
    y = np.clip(beta[c] + np.where(beta[c] > 0, -n, n), 0.0, mu_s)
    prec = np.bincount(c, 1.0 / s, minlength=M)
    hy = np.bincount(c, y / s, minlength=M)
    return prec.astype(np.float32), hy.astype(np.float32), beta


def _view(prec, hy, agent=0, count=0, pos=0):
    return View(
        stats=CellStats(jnp.asarray(prec), jnp.asarray(hy)),
        pos=jnp.int32(pos),
        agent=jnp.int32(agent),
        count=jnp.int32(count),
    )


def _view_sum_numpy(table, per_slot):
    """(A,) sum over each action's valid slots of per_slot[cell, band] (float64)."""
    c = np.where(table.valid, table.cells, 0)
    return np.where(table.valid, per_slot[c, table.band], 0.0).sum(axis=1)


# ------------------------------------------------------------------ registry


@pytest.mark.parametrize("policy", NEW)
def test_module_and_config(policy):
    assert policy in available()
    text = (resources.files("nats_jax.conf.policy") / f"{policy}.yaml").read_text()
    assert f"name: {policy}" in text.splitlines()
    assert text.lstrip().startswith("#")  # a comment line says what it is
    pol = _policy(_spec(policy))
    assert isinstance(pol, Policy)


# ------------------------------------------------------------------ through the simulator


@pytest.mark.parametrize("policy,mode", [(p, "async") for p in NEW] + [("rsi", "sync")])
def test_simulated_actions_are_valid(policy, mode):
    T = T_POINT if policy == "point" else 12
    spec = _spec(policy, T=T, mode=mode)
    res = run_cell(spec, make_params(k=2), seed=0, trials=TRIALS)
    any_valid = _policy(spec).table.any_valid
    a = np.asarray(res.records.action)
    assert a.shape == (TRIALS, T)
    assert ((a >= 0) & (a < any_valid.shape[0])).all()
    assert any_valid[a].all()
    partial = np.asarray(res.records.partial)
    assert np.isfinite(partial).all() and (partial >= 0).all() and (partial <= 1).all()


# ------------------------------------------------------------------ rnd


def test_rnd_is_uniform_over_valid_actions():
    pol = _policy(_spec("rnd"))
    valid = pol.table.any_valid
    n = 40_000
    prec, hy, _ = _random_stats(np.random.default_rng(0), 20)
    keys = jax.random.split(jax.random.PRNGKey(1), n)
    a = np.asarray(jax.jit(jax.vmap(lambda k: pol.decide(k, _view(prec, hy), make_params())))(keys))
    assert valid[a].all()
    counts = np.bincount(a, minlength=valid.shape[0])[valid]
    df = counts.size - 1
    chi2 = ((counts - n / counts.size) ** 2 / (n / counts.size)).sum()
    assert (counts > 0).all()
    assert chi2 < df + 6 * math.sqrt(2 * df)  # chi-square(df): mean df, sd sqrt(2 df)


# ------------------------------------------------------------------ point


def test_point_decide_follows_boustrophedon_per_agent():
    pol = _policy(_spec("point"))
    order = _boustrophedon_numpy(N1, N2)
    assert order[: N1 + 1].tolist() == [0, 1, 2, 3, 4, 5, 11]
    decide = jax.jit(pol.decide)
    rng = np.random.default_rng(0)
    p = make_params()
    for j in range(J):
        for n in range(M // J + 3):  # past M to see the wrap
            prec, hy, _ = _random_stats(rng, 10)  # data and key must not matter
            a = int(decide(jax.random.PRNGKey(n), _view(prec, hy, agent=j, count=n), p))
            assert a == order[(j + n * J) % M]
            # point actions sense exactly one cell, at band 0, from that cell
            assert pol.table.valid[a].sum() == 1 and pol.table.band[a, 0] == 0
            assert pol.table.cells[a, 0] == a == pol.table.pos[a]
    # With a padded agent axis the stride is the number of agents taking part.
    p1 = make_params(n_agents=1)
    for n in range(M + 2):
        assert (
            int(decide(jax.random.PRNGKey(0), _view(*_random_stats(rng, 0)[:2], count=n), p1))
            == order[n % M]
        )


@pytest.mark.parametrize("mode", ["async", "sync"])
def test_point_senses_every_cell_in_M_measurements(mode):
    order = _boustrophedon_numpy(N1, N2)
    spec = _spec("point", T=T_POINT, mode=mode)
    # jitter 0: agents alternate, so the completion order is the boustrophedon itself.
    a = np.asarray(run_cell(spec, make_params(k=2, jitter=0.0), 0, TRIALS).records.action)
    for row in a:
        assert row.tolist() == np.concatenate([order, order[: T_POINT - M]]).tolist()
    if mode == "sync":  # with jitter a sync round still hands out one cell per agent
        a = np.asarray(run_cell(spec, make_params(k=2, jitter=0.5), 1, TRIALS).records.action)
        for row in a:
            assert sorted(row[:M].tolist()) == list(range(M))


# ------------------------------------------------------------------ deterministic policies


@pytest.mark.parametrize("policy", ["point", "ig", "rsi"])
def test_deterministic_given_identical_data(policy):
    """Identical data give identical actions whatever the key. Point's action depends on
    (agent, count) by design, so those are held fixed; ig and rsi also ignore them, so
    all agents with the same data choose the same action."""
    pol = _policy(_spec(policy))
    p = make_params(k=3)
    n = 8
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    fixed = policy == "point"
    agents = jnp.full(n, 1, jnp.int32) if fixed else jnp.arange(n, dtype=jnp.int32) % J
    counts = jnp.full(n, 4, jnp.int32) if fixed else 3 * jnp.arange(n, dtype=jnp.int32)
    f = jax.jit(
        jax.vmap(
            lambda k, j, c, pr, h: pol.decide(k, View(CellStats(pr, h), c % M, j, c), p),
            in_axes=(0, 0, 0, None, None),
        )
    )
    rng = np.random.default_rng(3)
    for n_read in (0, 15, 60):
        prec, hy, _ = _random_stats(rng, n_read)
        a = np.asarray(f(keys, agents, counts, prec, hy))
        assert (a == a[0]).all()
        assert (np.asarray(f(keys[::-1], agents, counts, prec, hy)) == a).all()


# ------------------------------------------------------------------ ig


def _numpy_sbl_var(prec, hy, a=0.1, b=1.0, gamma0=1e8, em_iters=30):
    """model §3 EM, diagonal: posterior variance V_mm after the final E-step."""
    prec, hy = prec.astype(float), hy.astype(float)
    g = np.full(M, gamma0)
    for _ in range(em_iters):
        V = 1.0 / (1.0 / g + prec)
        g = (V + (V * hy) ** 2 + 2 * b) / (1 + 2 * a)
    return 1.0 / (1.0 / g + prec)


def test_ig_maximizes_the_information_gain():
    pol = _policy(_spec("ig"))
    table = pol.table
    decide = jax.jit(pol.decide)
    p = make_params()
    rng = np.random.default_rng(5)
    for n_read in (0, 10, 40, 120):
        prec, hy, _ = _random_stats(rng, n_read)
        V = _numpy_sbl_var(prec, hy)
        ig = _view_sum_numpy(table, 0.5 * np.log1p(V[:, None] / BAND_VAR[None, :]))
        ig = np.where(table.any_valid, ig, -np.inf)
        a = int(decide(jax.random.PRNGKey(0), _view(prec, hy), p))
        assert table.any_valid[a]
        # float32 sums of mathematically tied views may differ in the last bits
        assert ig[a] >= ig.max() - 1e-5 * abs(ig.max())


# ------------------------------------------------------------------ bints


def _gauss_pdf(y, m, s):
    return np.exp(-((y - m) ** 2) / (2 * s)) / np.sqrt(2 * np.pi * s)


def test_bints_posterior_equals_bayes_rule():
    """pi_m = p L1 / (p L1 + (1 - p) L0), products of Gaussian densities, p = k/M."""
    rng = np.random.default_rng(7)
    k, mu_s = 4, 1.0
    bv = np.array([0.05, 0.1, 0.2])  # noisier than default so that pi stays interior
    p = make_params(k=k, mu_s=mu_s, sigma2=0.05, band_scale=(1.0, 2.0, 4.0))
    prec, hy = np.zeros(M), np.zeros(M)
    pi_hand = np.full(M, k / M)  # unread cells keep the prior
    for m in range(M - 3):
        n = 1 + m % 3
        s = bv[rng.integers(0, 3, n)]
        y = rng.uniform(0.0, 1.0, n)
        prec[m], hy[m] = (1 / s).sum(), (y / s).sum()
        L1, L0 = np.prod(_gauss_pdf(y, mu_s, s)), np.prod(_gauss_pdf(y, 0.0, s))
        pi_hand[m] = (k / M) * L1 / ((k / M) * L1 + (1 - k / M) * L0)
    pi = np.asarray(
        bints.posterior(jnp.asarray(prec, jnp.float32), jnp.asarray(hy, jnp.float32), p, M)
    )
    np.testing.assert_allclose(pi, pi_hand, rtol=2e-4, atol=1e-6)
    # the cases span confident and uncertain cells on both sides of 1/2
    assert (pi_hand < 0.01).any() and (pi_hand > 0.99).any()
    assert ((pi_hand > 0.2) & (pi_hand < 0.8)).sum() > 3
    est = np.asarray(
        _policy(_spec("bints")).estimate(
            jnp.asarray(prec, jnp.float32), jnp.asarray(hy, jnp.float32), p
        )
    )
    assert (est == (pi_hand > 0.5)).all()


def test_bints_decide_minimizes_expected_misclassifications():
    """Decision = argmin over valid views of the expected error count (NumPy, per slot,
    from the model §5 formulas) for the Thompson sample the key draws."""
    from scipy.stats import norm

    pol = _policy(_spec("bints"))
    table = pol.table
    decide = jax.jit(pol.decide)
    rng = np.random.default_rng(29)
    p = make_params(k=3)
    for trial in range(6):
        prec, hy, _ = _random_stats(rng, 10 * trial)
        key = jax.random.PRNGKey(trial)
        lo = np.asarray(bints.log_odds(jnp.asarray(prec), jnp.asarray(hy), p, M), float)
        bt = np.asarray(jax.random.bernoulli(key, jax.nn.sigmoid(jnp.asarray(lo, jnp.float32))))
        map_ = lo > 0
        c = np.where(table.valid, table.cells, 0)
        s = BAND_VAR[table.band]
        th = 0.5 - s * lo[c]
        err = np.where(bt[c], norm.cdf((th - 1.0) / np.sqrt(s)), norm.sf(th / np.sqrt(s)))
        inside = np.zeros((table.cells.shape[0], M + 1), bool)  # column M: invalid slots
        np.put_along_axis(inside, np.where(table.valid, table.cells, M), True, axis=1)
        outside = np.where(inside[:, :M], 0, (bt != map_)[None, :]).sum(axis=1)
        L = outside + np.where(table.valid, err, 0.0).sum(axis=1)
        L = np.where(table.any_valid, L, np.inf)
        a = int(decide(key, _view(prec, hy), p))
        assert table.any_valid[a]
        assert L[a] <= L.min() + 1e-4, (trial, L[a], L.min())


@pytest.mark.parametrize("k", [0, M])
def test_bints_extreme_priors_are_finite(k):
    prec, hy, _ = _random_stats(np.random.default_rng(0), 50)
    p = make_params(k=k)
    pol = _policy(_spec("bints"))
    lo = np.asarray(bints.log_odds(jnp.asarray(prec), jnp.asarray(hy), p, M))
    assert np.isfinite(lo).all() and (np.abs(lo) <= bints.LOGIT_CLIP).all()
    est = np.asarray(pol.estimate(jnp.asarray(prec), jnp.asarray(hy), p))
    assert (est == (k == M)).all()
    a = int(jax.jit(pol.decide)(jax.random.PRNGKey(0), _view(prec, hy), p))
    assert pol.table.any_valid[a]


def test_bints_reward_matches_monte_carlo():
    """error_table + current error = P(MAP after one reading is wrong | beta_t), by
    simulating the reading and applying Bayes rule in NumPy."""
    rng = np.random.default_rng(11)
    mu_s = 1.0
    lo = np.array([-6.0, -2.0, -0.3, 0.0, 0.4, 2.5, 7.0, -1.0])
    bt = np.array([1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0]) * mu_s
    bv = np.array([0.005, 0.1, 0.3])
    tab = np.asarray(
        bints.error_table(
            jnp.asarray(bt, jnp.float32),
            jnp.asarray(lo, jnp.float32),
            jnp.asarray(bv, jnp.float32),
            mu_s,
        )
    )
    cur = (bt > 0) != (lo > 0)
    N = 200_000
    for m in range(lo.size):
        for b, s in enumerate(bv):
            y = bt[m] + rng.normal(0.0, math.sqrt(s), N)
            lo_after = lo[m] + (mu_s * y - mu_s**2 / 2) / s  # Bayes rule, one reading
            err = np.mean((lo_after > 0) != (bt[m] > 0))
            tol = 6 * math.sqrt(max(err * (1 - err), 1 / N) / N) + 1e-4
            assert abs(tab[m, b] + cur[m] - err) < tol, (m, b, tab[m, b] + cur[m], err)


# ------------------------------------------------------------------ rsi


def _ig_closed_form(p1, lam, sigma):
    phi = lambda x: math.exp(-x * x / 2) / math.sqrt(2 * math.pi)  # noqa: E731
    p0 = 1 - p1
    t0 = p0 * math.log(p0 * phi(0) + p1 * phi(lam / sigma)) if p0 > 0 else 0.0
    t1 = p1 * math.log(p0 * phi(lam / sigma) + p1 * phi(0)) if p1 > 0 else 0.0
    return -t0 - t1


@pytest.mark.parametrize("sigma2", [0.005, 0.05, 0.5, 4.0])
def test_rsi_information_gain_closed_form(sigma2):
    p1 = np.concatenate([[0.0, 1e-6, 1e-3, 0.5, 1 - 1e-3, 1.0], np.linspace(0, 1, 41)])
    lam = 1.0
    want = np.array([_ig_closed_form(float(x), lam, math.sqrt(sigma2)) for x in p1])
    got = np.asarray(rsi.info_gain(jnp.asarray(p1, jnp.float32), lam, jnp.sqrt(sigma2)))
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=2e-6)
    assert np.argmax(got[6:]) == 20  # maximum at p1 = 1/2 (symmetric in p0, p1)


def _rsi_numpy(prec, hy, k, mu_s=1.0, err=0.05):
    """model §5 loop, literally: one-target posterior over the undeclared cells; declare
    the argmax while max pi > 1 - err and fewer than k are declared. Returns
    (declared (M,), pi (M,) over the rest)."""
    prec, hy = prec.astype(float), hy.astype(float)
    logl = mu_s * hy - mu_s**2 / 2 * prec  # log N(y; mu_s, s) - log N(y; 0, s), summed
    out = np.zeros(M, bool)

    def post():
        w = np.where(out, 0.0, np.exp(logl - logl[~out].max())) if (~out).any() else np.zeros(M)
        return w / w.sum() if w.sum() > 0 else w

    while out.sum() < k:
        pi = post()
        j = int(np.argmax(pi))
        if pi[j] > 1 - err:
            out[j] = True
        else:
            break
    return out, post()


def _planted_stats(rng, targets, n_read):
    """Random readings plus one band-0 and one band-2 reading of each planted target."""
    prec, hy, _ = _random_stats(rng, n_read)
    for c in targets:
        for s in (BAND_VAR[0], BAND_VAR[2]):
            prec[c] += 1 / s
            hy[c] += rng.uniform(0.8, 1.0) / s
    return prec.astype(np.float32), hy.astype(np.float32)


def test_rsi_declarations_match_the_design_loop():
    rng = np.random.default_rng(13)
    est = jax.jit(_policy(_spec("rsi")).estimate)
    n_declared = []
    for trial in range(60):
        targets = rng.choice(M, rng.integers(0, 5), replace=False)
        prec, hy = _planted_stats(rng, targets, int(rng.integers(0, 80)))
        k = int(rng.integers(0, 6))
        p = make_params(k=k)
        want, _ = _rsi_numpy(prec, hy, k)
        got = np.asarray(est(jnp.asarray(prec), jnp.asarray(hy), p))
        assert (got == want).all(), trial
        assert got.sum() <= k
        n_declared.append(got.sum())
    assert len(set(n_declared)) >= 4  # the cases span several declaration counts


def test_rsi_stops_at_k():
    """Targets with well separated evidence are declared strongest first, up to k; two
    with equal evidence split the one-target posterior and neither is declared."""
    prec, hy = np.zeros(M, np.float32), np.zeros(M, np.float32)
    targets = [20, 3, 11]  # strongest first: 3, 2 and 1 band-0 readings of 0.9
    for n, c in zip((3, 2, 1), targets):
        prec[c], hy[c] = n / BAND_VAR[0], n * 0.9 / BAND_VAR[0]
    est = jax.jit(_policy(_spec("rsi")).estimate)
    for k in range(6):
        got = np.asarray(est(jnp.asarray(prec), jnp.asarray(hy), make_params(k=k)))
        assert set(np.flatnonzero(got)) == set(targets[: min(k, 3)]), k
    prec[5], hy[5] = prec[20], hy[20]  # a twin of the strongest
    got = np.asarray(est(jnp.asarray(prec), jnp.asarray(hy), make_params(k=2)))
    assert not got.any()


def test_rsi_decide_maximizes_information_gain():
    pol = _policy(_spec("rsi"))
    table = pol.table
    decide = jax.jit(pol.decide)
    rng = np.random.default_rng(19)
    for n_read, targets in [(0, []), (30, [4]), (60, [2, 27]), (90, [8])]:
        prec, hy = _planted_stats(rng, targets, n_read)
        k = 3
        _, pi = _rsi_numpy(prec, hy, k)
        p1 = _view_sum_numpy(table, np.repeat(pi[:, None], 3, axis=1))
        ig = np.array([_ig_closed_form(min(float(x), 1.0), 1.0, math.sqrt(0.005)) for x in p1])
        ig = np.where(table.any_valid, ig, -np.inf)
        a = int(decide(jax.random.PRNGKey(0), _view(prec, hy), make_params(k=k)))
        assert table.any_valid[a]
        assert ig[a] >= ig.max() - 1e-5 * abs(ig.max())


# ------------------------------------------------------------------ nats_flat


def test_nats_flat_belief_is_flat_and_world_is_not():
    p = make_params(sigma2=0.01, band_scale=(1.0, 4.0, 9.0))
    flat = _policy(_spec("nats_flat"))
    aware = _policy(_spec("nats"))
    np.testing.assert_allclose(np.asarray(flat.belief_var(p)), [0.01] * 3, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(aware.belief_var(p)), [0.01, 0.04, 0.09], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(p.band_var), [0.01, 0.04, 0.09], rtol=1e-6)
    assert (flat.table.cells == fov_table(GRID).cells).all()


# ------------------------------------------------------------------ float64


@pytest.mark.parametrize("policy", NEW)
def test_decide_and_estimate_in_float64(x64, policy):
    pol = _policy(_spec(policy))
    p = make_params(k=3)
    prec, hy, _ = _random_stats(np.random.default_rng(23), 40)
    prec, hy = prec.astype(np.float64), hy.astype(np.float64)
    a = jax.jit(pol.decide)(jax.random.PRNGKey(0), _view(prec, hy), p)
    assert a.dtype == jnp.int32 and pol.table.any_valid[int(a)]
    est = pol.estimate(jnp.asarray(prec), jnp.asarray(hy), p)
    assert est.dtype == jnp.bool_ and est.shape == (M,)
