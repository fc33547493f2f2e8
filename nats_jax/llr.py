"""Likelihood-ratio estimate of the support (`estimate: llr`).

Every cell holds 0 or mu_s (model §2). For a reading y of a cell with noise variance s,
strictly inside (0, mu_s), the densities are
    one-sided: empty y = |n|: 2 phi_s(y);     target y = mu_s - |n|: 2 phi_s(mu_s - y)
    gaussian:  empty: phi_s(y);                target: phi_s(y - mu_s)   (any y)
with phi_s the N(0, s) density, so in both models the log-likelihood ratio of target
against empty is
    l(y, s) = mu_s (2 y - mu_s) / (2 s),
linear in y and 1/s: over a cell's readings it sums to mu_s hy - mu_s^2 / 2 prec of the
sufficient statistics (prec = sum 1/s, hy = sum y/s; the variances those of the
policy's belief, `Policy.belief_var`). The one-sided clip adds two point masses of the
same weight 2 (1 - Phi(mu_s / sqrt(s))): y = mu_s only where an empty cell's |n| >=
mu_s, y = 0 only where a target's. Their likelihood ratio is exactly 0 (y = mu_s) and
infinite (y = 0): one such reading decides its cell. A clipped reading therefore
replaces its term l(mu_s, s) = mu_s^2 / (2 s) or l(0, s) = -mu_s^2 / (2 s) by -CLIP or
+CLIP nats (`clip_evidence`, summed per cell like prec and hy). CLIP is finite
(30 nats, odds 1e13) so that a target reading rounded onto mu_s in float32 (|n| below
mu_s 2^-25, probability about 2e-7 per target reading) cannot decide a cell for good:
interior evidence overturns it, which under the model happens with probability below
e^-30. Gaussian noise has no clip: every reading is interior.

The estimate declares cell m a target when its posterior log-odds under a prior
P(target) = 1/M (about one target a priori; k is not known, as for NATS) are positive:
    lo_m = -log(M - 1) + mu_s hy_m - mu_s^2 / 2 prec_m + clip_m > 0.
With the world's variances this is the exact per-cell posterior: it converges to the
truth in every cell read often enough, whatever sigma2, where model §8's SBL mean of
one-sided readings keeps empty cells' positive bias E|n| (see README, "Noise
robustness"). Cells never read have lo = -log(M - 1) <= 0: empty.
"""

from __future__ import annotations

import jax.numpy as jnp

from nats_jax.types import Params

CLIP = 30.0  # nats of evidence of one clipped one-sided reading (exactly infinite)


def clip_evidence(y, w, mu_s, one_sided: bool):
    """(Q,) per reading: what a clipped reading adds to mu_s hy - mu_s^2/2 prec to make
    its cell's log-likelihood ratio exact: -CLIP - mu_s^2 w / 2 at y = mu_s (only an empty
    cell reads it), CLIP + mu_s^2 w / 2 at y = 0 (only a target), 0 elsewhere, in
    invalid slots (w = 0) and under gaussian noise. w = 1/s of each reading; one_sided a
    bool or a traced bool ()."""
    if one_sided is False:
        return jnp.zeros_like(w)
    sign = jnp.where(y >= mu_s, -1.0, jnp.where(y <= 0, 1.0, 0.0))
    out = jnp.where(w > 0, sign * (CLIP + 0.5 * mu_s**2 * w), 0.0).astype(w.dtype)
    if one_sided is not True:  # a traced bool (world.noise_one_sided)
        out = jnp.where(one_sided, out, jnp.zeros_like(w))
    return out


def log_odds(prec, hy, clip, mu_s, M: int):
    """(..., M) posterior log-odds of a target in each cell, prior 1/M (module docstring)."""
    return -jnp.log(M - 1.0) + mu_s * hy - 0.5 * mu_s**2 * prec + clip


def estimate(prec, hy, clip, params: Params):
    """bool (..., M): cells whose posterior log-odds are positive."""
    return log_odds(prec, hy, clip, params.mu_s, prec.shape[-1]) > 0
