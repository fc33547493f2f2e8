"""NATS design stage: exact expected posterior error of every candidate action (DESIGN 4).

For action a with valid slots (c_q, s_q), Gamma fixed and y ~ N(X_a beta_t, S_a):
    L(a) = ||beta_t - E mu'||^2 + trace(Cov mu').
With one-hot rows L decomposes per cell, so a decision costs O(M * bands) for a table
plus one gather-sum over the (A, Q) slots.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_factor, cho_solve

from nats_jax.world import ActionTable


def _delta(bt, hy, P, s):
    """Change of the per-cell expected squared error when cell (bt, hy, P) gets one
    reading of variance s: (bt - (hy + bt/s)/(P + 1/s))^2 + (1/s)/(P + 1/s)^2 - cur."""
    w = 1.0 / s
    P1 = P + w
    return (bt - (hy + bt * w) / P1) ** 2 + w / P1**2 - (bt - hy / P) ** 2


def current_error(beta_t, prec, hy, gamma):
    """sum_m (beta_t,m - mu_m)^2 with mu = hy / (1/gamma + prec); shape (...,)."""
    P = 1.0 / gamma + prec
    return jnp.sum((beta_t - hy / P) ** 2, axis=-1)


def delta_table(beta_t, prec, hy, gamma, band_var):
    """(M, B) table of per-cell error changes for one reading in each band.

    band_var (B,) are the belief's band variances.
    """
    P = 1.0 / gamma + prec
    return _delta(beta_t[:, None], hy[:, None], P[:, None], band_var[None, :])


DENSE_VIEW_LIMIT = 2**25  # entries of the dense view matrix (128 MiB in float32)


def make_view_sum(table: ActionTable, M: int, n_bands: int):
    """f(delta (M, B)) -> (A,) sum over each action's valid slots of delta[cell, band].

    Built once per action table. Up to DENSE_VIEW_LIMIT entries it is a product with a
    fixed 0/1 matrix W (M*B, A): under vmap over trials XLA CPU turns that into one
    GEMM, about 15x faster than the equivalent batched gather. Larger grids fall back
    to a gather over the (A, Q) slots (invalid slots point at a zero row).
    """
    A = table.cells.shape[0]
    flat = np.where(table.valid, table.cells * n_bands + table.band, M * n_bands)
    if M * n_bands * A <= DENSE_VIEW_LIMIT:
        W = np.zeros((M * n_bands + 1, A), np.float32)
        np.add.at(W, (flat, np.broadcast_to(np.arange(A)[:, None], flat.shape)), 1.0)
        W = W[:-1]

        def view_sum(delta):
            return delta.reshape(-1) @ jnp.asarray(W, delta.dtype)
    else:
        idx = jnp.asarray(flat)

        def view_sum(delta):
            padded = jnp.append(delta.reshape(-1), 0.0)
            return jnp.take(padded, idx, axis=0).sum(axis=-1)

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
    default, keeps every valid action, DESIGN 4), or every valid action when none lies
    that close. mean_c is the mean over the candidates. Ties go to the lowest action
    index (argmax returns the first maximum). With alpha = 0 the travel term vanishes;
    a zero mean (all candidates at distance 0) leaves the term 0 rather than 0/0.
    """
    near = valid & (dist <= radius)
    cand = jnp.where(jnp.any(near), near, valid)
    n = jnp.maximum(jnp.sum(cand), 1)
    mL = jnp.sum(jnp.where(cand, L, 0.0)) / n
    md = jnp.sum(jnp.where(cand, dist, 0.0)) / n
    score = -L / jnp.where(mL > 0, mL, 1.0) - alpha * dist / jnp.where(md > 0, md, 1.0)
    return jnp.argmax(jnp.where(cand, score, -jnp.inf))
