"""Tests for nats_jax/sbl.py: SBL posterior (diagonal and dense), Thompson samples,
binarize and the support estimate (model §3 and 8)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nats_jax import sbl

A_HYP, B_HYP = 0.1, 1.0  # model §3 defaults of the InvGamma hyperprior


def _one_hot_stats(rng, M, R, band_var=(0.005, 0.02, 0.045)):
    """Random one-hot readings -> (prec, hy) and the equivalent dense (X, s, y)."""
    c = rng.integers(0, M - 2, R)  # the last two cells are never read (prior only)
    s = rng.choice(np.asarray(band_var), R)
    y = rng.random(R)
    prec = np.bincount(c, 1.0 / s, minlength=M)
    hy = np.bincount(c, y / s, minlength=M)
    X = np.zeros((R, M))
    X[np.arange(R), c] = 1.0
    return prec, hy, X, s, y


def _numpy_sbl(P, h, a, b, gamma0, em_iters):
    """Independent reference: the model §3 EM loop with an explicit inverse."""
    M = P.shape[0]
    gamma = np.full(M, gamma0, np.float64)
    for _ in range(em_iters):
        V = np.linalg.inv(np.diag(1.0 / gamma) + P)
        mu = V @ h
        gamma = (np.diag(V) + mu**2 + 2 * b) / (1 + 2 * a)
    V = np.linalg.inv(np.diag(1.0 / gamma) + P)
    return V @ h, V, gamma


# ---------------------------------------------------------------- posteriors


@pytest.mark.parametrize("em_iters", [0, 1, 30])
def test_posterior_diag_equals_dense_on_one_hot(x64, em_iters):
    rng = np.random.default_rng(0)
    M = 12
    prec, hy, X, s, y = _one_hot_stats(rng, M, R=40)
    # Dense statistics from the rows must equal diag(prec), hy (sufficient statistics).
    P = X.T @ (X / s[:, None])
    h = X.T @ (y / s)
    np.testing.assert_allclose(P, np.diag(prec), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(h, hy, rtol=1e-12)

    mu_d, var_d, g_d = sbl.posterior_diag(prec, hy, em_iters=em_iters)
    mu_f, cov_f, g_f = sbl.posterior_dense(jnp.asarray(P), jnp.asarray(h), em_iters=em_iters)
    assert mu_d.dtype == jnp.float64 and mu_f.dtype == jnp.float64
    # float64, both exact for diagonal data: agree to 1e-9 relative (unread cells keep
    # variance ~ gamma ~ 1e8/1.2^iters, so compare relatively).
    np.testing.assert_allclose(mu_d, mu_f, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(var_d, np.diag(cov_f), rtol=1e-9)
    np.testing.assert_allclose(g_d, g_f, rtol=1e-9)
    off = np.asarray(cov_f) - np.diag(np.diag(cov_f))
    assert np.max(np.abs(off)) < 1e-9 * np.max(np.abs(np.diag(cov_f)))
    # Unread cells: mu = 0 and gamma shrinks from gamma0 as the M-step prescribes.
    assert np.all(np.asarray(mu_d)[-2:] == 0)
    if em_iters:
        assert np.all(np.asarray(g_d)[-2:] < 1e8)


def test_posterior_diag_equals_dense_float32():
    rng = np.random.default_rng(1)
    M = 10
    prec, hy, X, s, y = _one_hot_stats(rng, M, R=30)

    def f32(v):
        return jnp.asarray(v, jnp.float32)

    mu_d, var_d, g_d = sbl.posterior_diag(f32(prec), f32(hy))
    mu_f, cov_f, g_f = sbl.posterior_dense(f32(np.diag(prec)), f32(hy))
    assert mu_d.dtype == jnp.float32
    # float32: loose rtol 1e-4 (30 EM iterations of O(1) arithmetic).
    np.testing.assert_allclose(mu_d, mu_f, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(var_d, np.diag(cov_f), rtol=1e-4)
    np.testing.assert_allclose(g_d, g_f, rtol=1e-4)


def test_posterior_diag_matches_numpy(x64):
    rng = np.random.default_rng(2)
    M = 12
    prec, hy, *_ = _one_hot_stats(rng, M, R=40)
    mu_r, V_r, g_r = _numpy_sbl(np.diag(prec), hy, A_HYP, B_HYP, 1e8, 30)
    mu, var, g = sbl.posterior_diag(prec, hy)
    np.testing.assert_allclose(mu, mu_r, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(var, np.diag(V_r), rtol=1e-9)
    np.testing.assert_allclose(g, g_r, rtol=1e-9)


@pytest.mark.parametrize(
    "R,gamma0,a,b,em_iters",
    [
        (20, 1e8, 0.1, 1.0, 30),  # overdetermined, model §3 defaults
        (5, 1.0, 0.1, 1.0, 30),  # underdetermined rows, moderate gamma0
        (20, 3.0, 0.5, 0.2, 7),  # other hyperparameters
    ],
)
def test_posterior_dense_matches_numpy(x64, R, gamma0, a, b, em_iters):
    rng = np.random.default_rng(3)
    M = 8
    X = rng.normal(size=(R, M))
    s = rng.choice([0.005, 0.02, 0.045], R)
    beta = np.zeros(M)
    beta[[1, 5]] = 1.0
    y = X @ beta + np.sqrt(s) * rng.normal(size=R)
    P = X.T @ (X / s[:, None])
    h = X.T @ (y / s)
    mu_r, V_r, g_r = _numpy_sbl(P, h, a, b, gamma0, em_iters)
    mu, cov, g = sbl.posterior_dense(P, h, a=a, b=b, gamma0=gamma0, em_iters=em_iters)
    # float64; Cholesky vs explicit inverse: agree to 1e-7 relative.
    np.testing.assert_allclose(mu, mu_r, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(cov, V_r, rtol=1e-7, atol=1e-9 * np.abs(V_r).max())
    np.testing.assert_allclose(g, g_r, rtol=1e-7)
    np.testing.assert_allclose(cov, np.asarray(cov).T, rtol=1e-12, atol=1e-15)


def test_em_iters_zero_is_plain_gaussian(x64):
    rng = np.random.default_rng(4)
    M, gamma0 = 6, 2.0
    prec = rng.random(M) * 50
    hy = rng.normal(size=M) * 10
    mu, var, g = sbl.posterior_diag(prec, hy, gamma0=gamma0, em_iters=0)
    np.testing.assert_array_equal(g, np.full(M, gamma0))
    np.testing.assert_allclose(var, 1.0 / (1.0 / gamma0 + prec), rtol=1e-12)
    np.testing.assert_allclose(mu, hy / (1.0 / gamma0 + prec), rtol=1e-12)

    X = rng.normal(size=(4, M))
    P = X.T @ X / 0.01
    h = X.T @ rng.normal(size=4) / 0.01
    mu, cov, g = sbl.posterior_dense(P, h, gamma0=gamma0, em_iters=0)
    A = np.diag(np.full(M, 1.0 / gamma0)) + P
    np.testing.assert_array_equal(g, np.full(M, gamma0))
    np.testing.assert_allclose(cov, np.linalg.inv(A), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(mu, np.linalg.solve(A, h), rtol=1e-8, atol=1e-12)


def test_posterior_broadcasts_over_batch(x64):
    rng = np.random.default_rng(5)
    B, M = 3, 6
    prec = rng.random((B, M)) * 10
    hy = rng.normal(size=(B, M))
    mu, var, g = sbl.posterior_diag(prec, hy)
    assert mu.shape == var.shape == g.shape == (B, M)
    P = np.stack([np.diag(p) for p in prec])
    mu_f, cov_f, g_f = sbl.posterior_dense(P, hy)
    assert cov_f.shape == (B, M, M)
    for i in range(B):
        mu_i, var_i, g_i = sbl.posterior_diag(prec[i], hy[i])
        np.testing.assert_allclose(mu[i], mu_i, rtol=1e-12)
        np.testing.assert_allclose(g[i], g_i, rtol=1e-12)
        np.testing.assert_allclose(mu_f[i], mu_i, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.diag(cov_f[i]), var_i, rtol=1e-9)


# ---------------------------------------------------------------- Thompson samples

N_SAMPLES = 40_000


def test_thompson_diag_moments():
    M = 6
    mu = jnp.array([0.0, 1.0, -0.5, 0.3, 2.0, 0.0], jnp.float32)
    var = jnp.array([1.0, 0.01, 0.25, 4.0, 1e-4, 0.5], jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), N_SAMPLES)
    S = np.asarray(jax.vmap(lambda k: sbl.thompson_diag(k, mu, var))(keys), np.float64)
    mu, var = np.asarray(mu, np.float64), np.asarray(var, np.float64)
    # Mean within 6 SE (SE = sqrt(V/N)); variance within 6 SE (Gaussian: V*sqrt(2/(N-1))).
    assert np.all(np.abs(S.mean(0) - mu) < 6 * np.sqrt(var / N_SAMPLES))
    assert np.all(np.abs(S.var(0, ddof=1) - var) < 6 * var * np.sqrt(2 / (N_SAMPLES - 1)))
    # Components are independent: off-diagonal correlations ~ 0 (SE ~ 1/sqrt(N)).
    C = np.corrcoef(S.T)
    assert np.all(np.abs(C - np.eye(M)) < 6 / np.sqrt(N_SAMPLES))


def test_thompson_dense_moments(x64):
    rng = np.random.default_rng(6)
    M = 5
    X = rng.normal(size=(8, M))
    P = X.T @ X / 0.5
    gamma = rng.uniform(0.5, 2.0, M)
    mu = rng.normal(size=M)
    V = np.linalg.inv(np.diag(1.0 / gamma) + P)
    keys = jax.random.split(jax.random.PRNGKey(1), N_SAMPLES)
    S = np.asarray(jax.vmap(lambda k: sbl.thompson_dense(k, jnp.asarray(mu), P, gamma))(keys))
    d = np.diag(V)
    # Mean: 6 SE with SE_i = sqrt(V_ii / N).
    assert np.all(np.abs(S.mean(0) - mu) < 6 * np.sqrt(d / N_SAMPLES))
    # Covariance entries: 6 SE with SE_ij = sqrt((V_ii V_jj + V_ij^2) / N) (Gaussian).
    C = np.cov(S.T)
    se = np.sqrt((np.outer(d, d) + V**2) / N_SAMPLES)
    assert np.all(np.abs(C - V) < 6 * se), (C, V)
    # The test has teeth: V is far from diagonal, so a diagonal sampler would fail it.
    assert np.max(np.abs(V - np.diag(d)) / se) > 6


# ---------------------------------------------------------------- binarize / estimate


def test_binarize_semantics():
    bt = jnp.array([-3.0, 0.2, 1.0, 0.5, 0.6, 0.0])
    # max(., 0) -> top = 1.0; strictly above 0.5 -> cells 2 and 4.
    np.testing.assert_array_equal(sbl.binarize(bt, 1.0), [0, 0, 1, 0, 1, 0])
    np.testing.assert_array_equal(sbl.binarize(bt, 2.5), [0, 0, 2.5, 0, 2.5, 0])
    # A large negative value does not pull the threshold down.
    np.testing.assert_array_equal(sbl.binarize(jnp.array([-10.0, 0.1, 0.04]), 1.0), [0, 1, 0])
    # All-zero and all-negative inputs stay zero (no NaN, no spurious support).
    for v in ([0.0, 0.0, 0.0], [-1.0, -0.2, -5.0]):
        out = np.asarray(sbl.binarize(jnp.array(v), 1.0))
        assert np.all(out == 0.0) and not np.isnan(out).any()
    # A single positive cell is always kept; equal maxima are all kept.
    np.testing.assert_array_equal(sbl.binarize(jnp.array([1e-6, 0.0, -1.0]), 1.0), [1, 0, 0])
    np.testing.assert_array_equal(sbl.binarize(jnp.array([0.7, 0.7, 0.1]), 1.0), [1, 1, 0])


def test_binarize_per_row_and_dtype():
    bt = jnp.array([[0.1, 0.9, 0.6], [3.0, 1.0, 2.0]], jnp.float32)
    out = sbl.binarize(bt, 1.0)
    assert out.dtype == jnp.float32
    # Threshold per row: 0.45 for row 0, 1.5 for row 1.
    np.testing.assert_array_equal(out, [[0, 1, 1], [1, 0, 1]])


def test_support_estimate():
    np.testing.assert_array_equal(
        sbl.support_estimate(jnp.array([1.0, 0.5, 0.51, -2.0])), [True, False, True, False]
    )
    np.testing.assert_array_equal(sbl.support_estimate(jnp.array([0.3, 0.3])), [True, True])
    for v in ([0.0, 0.0, 0.0], [-1.0, -0.1, -3.0]):
        assert not np.asarray(sbl.support_estimate(jnp.array(v))).any()
    # Per row along the last axis.
    est = sbl.support_estimate(jnp.array([[0.0, 0.0], [0.2, 1.0]]))
    np.testing.assert_array_equal(est, [[False, False], [False, True]])
