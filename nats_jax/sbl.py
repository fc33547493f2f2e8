"""Sparse Bayesian learning belief (model §3).

Prior beta_m ~ N(0, gamma_m), gamma_m ~ InvGamma(a, b). EM from gamma = gamma0 for
`em_iters` iterations, then a final E-step. Data enter as sufficient statistics:
diagonal form prec (M,), hy (M,) for one-hot sensing rows; dense form P (M, M), h (M,).

All functions are pure, un-jitted and broadcast over leading batch axes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular


def _m_step(var, mu, a, b):
    return (var + mu**2 + 2.0 * b) / (1.0 + 2.0 * a)


def posterior_diag(prec, hy, *, a=0.1, b=1.0, gamma0=1e8, em_iters: int = 30):
    """SBL posterior for diagonal data precision (exact for one-hot sensing).

    prec, hy: (..., M) with prec_m = sum 1/s over readings of cell m, hy_m = sum y/s.
    Returns (mu, var, gamma), each (..., M); var is the posterior variance V_mm.
    O(M) per EM iteration.

    The EM runs on the prior precision r = 1/gamma with one division per cell and
    iteration: with P = r + prec, V = 1/P and mu = hy/P, the M-step
    gamma' = (V + mu^2 + 2b) / (1 + 2a) is r' = (1 + 2a) P^2 / (P + hy^2 + 2b P^2),
    the same map in exact arithmetic (model §3), three times fewer divisions (the
    divisions were most of a decision's posterior at every grid size).
    """
    prec = jnp.asarray(prec)
    hy = jnp.asarray(hy)
    hy2 = hy * hy
    c = 1.0 + 2.0 * a

    def em(r, _):
        P = r + prec
        P2 = P * P
        return c * P2 / (P + hy2 + 2.0 * b * P2), None

    r0 = jnp.full(prec.shape, 1.0 / gamma0, prec.dtype)
    r, _ = jax.lax.scan(em, r0, None, length=em_iters)
    var = 1.0 / (r + prec)
    return var * hy, var, 1.0 / r


def _chol(P, gamma):
    """Lower Cholesky factor of diag(1/gamma) + P."""
    M = P.shape[-1]
    A = P + jnp.eye(M, dtype=P.dtype) * (1.0 / gamma)[..., None, :]
    return jnp.linalg.cholesky(A)


def posterior_dense(P, h, *, a=0.1, b=1.0, gamma0=1e8, em_iters: int = 30):
    """SBL posterior for any sensing rows: P = X^T S^-1 X (..., M, M), h = X^T S^-1 y (..., M).

    Each E-step factors diag(1/gamma) + P = L L^T and solves with L; no explicit
    inverse is formed. Returns (mu (..., M), cov (..., M, M), gamma (..., M)).
    """
    P = jnp.asarray(P)
    h = jnp.asarray(h)
    M = P.shape[-1]
    eye = jnp.broadcast_to(jnp.eye(M, dtype=P.dtype), P.shape)

    def e_step(gamma):
        L = _chol(P, gamma)
        mu = cho_solve((L, True), h[..., None])[..., 0]
        # diag(V) = column norms of L^-1 (triangular solve against I).
        Linv = solve_triangular(L, eye, lower=True)
        return L, mu, jnp.sum(Linv**2, axis=-2)

    def em(gamma, _):
        _, mu, var = e_step(gamma)
        return _m_step(var, mu, a, b), None

    gamma = jnp.full(h.shape, gamma0, P.dtype)
    gamma, _ = jax.lax.scan(em, gamma, None, length=em_iters)
    L, mu, _ = e_step(gamma)
    cov = cho_solve((L, True), eye)
    return mu, cov, gamma


def thompson_diag(key, mu, var):
    """Posterior sample mu + sqrt(V) z for the diagonal belief."""
    return mu + jnp.sqrt(var) * jax.random.normal(key, mu.shape, mu.dtype)


def thompson_dense(key, mu, P, gamma):
    """Posterior sample mu + L^-T z with L L^T = diag(1/gamma) + P."""
    L = _chol(P, gamma)
    z = jax.random.normal(key, mu.shape, mu.dtype)
    return mu + solve_triangular(L, z[..., None], lower=True, trans="T")[..., 0]


def binarize(beta_t, mu_s):
    """beta_t <- max(beta_t, 0), then mu_s * [beta_t > max(beta_t) / 2] (all 0 if max is 0)."""
    bt = jnp.maximum(beta_t, 0.0)
    top = jnp.max(bt, axis=-1, keepdims=True)
    return jnp.where(bt > top / 2, mu_s, 0.0).astype(bt.dtype)


def support_estimate(mu):
    """est = mu > max(mu)/2, all False if max(mu) <= 0 (model §8)."""
    top = jnp.max(mu, axis=-1, keepdims=True)
    return (mu > top / 2) & (top > 0)
