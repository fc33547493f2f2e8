"""NATS-exact: NATS's decision from a belief whose likelihood is the world's own.

NATS (model §3-4) decides from an SBL belief with a zero-mean Gaussian likelihood; under
the one-sided clipped detector of model §2 an empty cell reads +|n|, and that belief
takes the bias E|n| for signal (README, "Noise robustness"). This policy keeps NATS's
structure (a Thompson sample of the belief, the action that minimises the expected
error of the updated belief against the sample, NATS's travel term and radius) with a
belief built on the exact likelihood of the readings and a learned sparsity.

Belief. Every cell holds beta_m in {0, mu_s} (model §2). Given the target fraction rho
the cells are independent with P(beta_m = mu_s) = rho, and rho has the hyperprior
    rho ~ Beta(A0, B0),  A0 = 2, B0 = 2   (mode 1/2, one pseudo-target and one
                                           pseudo-empty cell: all but flat).
k is never read (tests/test_nats_exact.py changes k and compares the belief).
The likelihood is the world's: with the statistics prec = sum 1/s, hy = sum y/s of a
cell's readings (s the world's depth-aware band variances, `belief_var`) and the clip
evidence `clip` (`nats_jax.llr.clip_evidence`, summed per cell), the log-likelihood
ratio of target against empty of all its readings is exactly (nats_jax/llr.py)
    E_m = mu_s hy_m - mu_s^2 / 2 prec_m + clip_m,
the same interior term for one-sided half-normal and Gaussian readings, plus the point
masses of the one-sided clip: a reading of mu_s only an empty cell gives, one of 0 only
a target (+-CLIP = 30 nats each, `llr.CLIP`). Gaussian noise has no clip (clip = 0).
Given rho, the posterior log-odds of a target are lo_m = logit(rho) + E_m.

rho is learned by EM, as SBL learns gamma (MAP of rho under its Beta prior): E-step
pi_m = sigmoid(logit(rho) + E_m), M-step rho = (sum_m pi_m + A0 - 1) / (M + A0 + B0 - 2).
A cell never read (prec_m = 0) has pi_m = rho exactly, so the same fixed points solve
rho = (sum_{read m} pi_m + A0 - 1) / (M_read + A0 + B0 - 2), which we iterate EM_ITERS
times from the prior mode (1/2): unread cells no longer slow the iteration down. With
no data rho is the prior mode. The posterior is (lo (M,), rho ()); rho's own
uncertainty is not carried (as SBL does not carry gamma's).

Decision. Thompson sample beta_t,m = mu_s Bernoulli(sigmoid(lo_m)), independent cells.
The error of a belief is the number of cells its MAP (lo > 0) gets wrong; L(a) is its
expected value after action a's readings (drawn from the world's noise model with the
belief's band variances), counted twice: against the sample beta_t as the truth
(NATS's target) and with the truth drawn from the belief itself (the Bayes risk,
sum_m min(pi_m, 1 - pi_m) now). The sample term randomises the choice (agents in flight
do not pile onto one view) and keeps NATS's Thompson structure; the belief term is its
expectation over samples, which a single sample estimates badly where a cell is
confidently wrong: a target at lo = -5 is sampled once in 150 decisions, and without
the belief term such cells stay wrong for the rest of a run (1-6% of trials at T = 256
in the noise study), while every unread cell's risk pi = rho also draws the search
into unread ground.
One reading of cell c with variance s and sd = sqrt(s) moves lo to lo + l(y); interior
readings flip the MAP across the threshold th = mu_s / 2 - s lo / mu_s (l(y) = mu_s
(2y - mu_s) / (2s) is increasing in y), so the exact per-slot error probabilities are,
with Phi the standard normal cdf, u(x) = clip(x, 0, mu_s) and p_c = 2 (1 - Phi(mu_s/sd))
the mass of each clip point:
- one-sided, beta = 0 (y = |n| on (0, mu_s); y = mu_s with mass p_c: lo - CLIP):
    e0 = 2 (Phi(mu_s/sd) - Phi(u(th)/sd)) + p_c [lo - CLIP > 0]
- one-sided, beta = mu_s (y = mu_s - |n| on (0, mu_s); y = 0 with mass p_c: lo + CLIP):
    e1 = 2 (Phi(mu_s/sd) - Phi(u(mu_s - th)/sd)) + p_c [lo + CLIP <= 0]
- Gaussian: e0 = 1 - Phi(th/sd), e1 = Phi((th - mu_s)/sd) (BinTS's).
Per slot the expected error after the reading is e(beta_t) + pi e1 + (1 - pi) e0, and
now [beta_t != MAP] + min(pi, 1 - pi). A view's cells are distinct, so
    L(a) = sum_m cur_m + sum_q valid_q (after[c_q, b_q] - cur_{c_q}),
an (M, B) table and one `reward.make_view_sum` stencil sum (model §12); e0 and e1 are
tested against Monte Carlo of `world.observe`. L >= 0, so NATS's score
-L/mean(L) - alpha dist/mean(dist) and radius apply unchanged (`reward.choose_travel`;
alpha = 0: argmin L, ties to the lowest index).

Estimate (model §8's "each policy's own"): the posterior support lo > 0 of the pooled
data (rho learned from them too).

Statistics. The belief reads the clip evidence, so the simulator keeps it per agent
(`Policy.clip`, View.clip) and calls belief(prec, hy, params, clip).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import ndtr

from nats_jax import llr, reward
from nats_jax.sensing import Sensor, pyramid
from nats_jax.types import Params, Policy, Spec, View
from nats_jax.world import N_BANDS, noise_one_sided

A0, B0 = 2.0, 2.0  # Beta hyperprior of the target fraction rho (module docstring)
EM_ITERS = 20  # EM iterations of rho
RHO_MIN = 1e-6  # rho stays in [RHO_MIN, 1 - RHO_MIN] (logit finite; k = 0 and M fit)


def evidence(prec, hy, clip, mu_s):
    """(..., M) exact log-likelihood ratio E_m of target against empty (module docstring);
    clip None: no clipped readings (Gaussian noise)."""
    e = mu_s * hy - 0.5 * mu_s**2 * prec
    return e if clip is None else e + clip


def learn_rho(E, read, iters: int = EM_ITERS):
    """() MAP of the target fraction by EM (module docstring): E (M,) evidence, read bool
    (M,) cells with readings. Sums in a fixed order (`reward.fixed_sum`): batch-free."""
    M_read = reward.fixed_sum(read.astype(E.dtype))
    den = M_read + (A0 + B0 - 2.0)

    def em(rho, _):
        pi = jax.nn.sigmoid(jnp.log(rho) - jnp.log1p(-rho) + E)
        s = reward.fixed_sum(jnp.where(read, pi, 0.0))
        return jnp.clip((s + A0 - 1.0) / den, RHO_MIN, 1.0 - RHO_MIN), None

    rho0 = jnp.asarray((A0 - 1.0) / (A0 + B0 - 2.0), E.dtype)
    rho, _ = jax.lax.scan(em, rho0, None, length=iters)
    return rho


def posterior(prec, hy, params: Params, clip=None):
    """(lo (..., M), rho (...)): posterior log-odds of a target per cell and the learned
    target fraction (module docstring). Reads prec, hy, clip and mu_s, never k."""
    E = evidence(prec, hy, clip, params.mu_s)
    read = prec > 0
    fn = learn_rho
    for _ in range(E.ndim - 1):
        fn = jax.vmap(fn)
    rho = fn(E, read)
    lo = (jnp.log(rho) - jnp.log1p(-rho))[..., None] + E
    return lo, rho


def slot_errors(lo, band_var, mu_s, one_sided: bool):
    """(e0, e1), each (M, B): P(the MAP of cell m is wrong after one reading of band b),
    given beta_m = 0 (e0) or beta_m = mu_s (e1); the module docstring's closed forms."""
    s = band_var[None, :]
    sd = jnp.sqrt(s)
    lo_ = lo[:, None]
    th = 0.5 * mu_s - (s / mu_s) * lo_
    if one_sided is False:
        return ndtr(-th / sd), ndtr((th - mu_s) / sd)
    top = mu_s / sd
    pc = 2.0 * ndtr(-top)  # mass of each clip point
    # Phi(a) - Phi(b) as Phi(-b) - Phi(-a): accurate where both are near 1.
    e0 = 2.0 * (ndtr(-jnp.clip(th, 0.0, mu_s) / sd) - ndtr(-top)) + pc * (lo_ > llr.CLIP)
    e1 = 2.0 * (ndtr(-jnp.clip(mu_s - th, 0.0, mu_s) / sd) - ndtr(-top)) + pc * (lo_ <= -llr.CLIP)
    if one_sided is not True:  # a traced bool (world.noise_one_sided): select the model
        e0 = jnp.where(one_sided, e0, ndtr(-th / sd))
        e1 = jnp.where(one_sided, e1, ndtr((th - mu_s) / sd))
    return e0, e1


def current_error(beta_t, lo):
    """(M,) expected error of each cell's MAP now: [beta_t != MAP] + min(pi, 1 - pi)."""
    pi = jax.nn.sigmoid(lo)
    return ((beta_t > 0) != (lo > 0)).astype(lo.dtype) + jnp.where(lo > 0, 1.0 - pi, pi)


def error_table(beta_t, lo, band_var, mu_s, one_sided: bool):
    """(M, B) change of the expected error (module docstring) when cell m gets one
    reading of band b: P(err | beta_t) + pi e1 + (1 - pi) e0 - `current_error`."""
    e0, e1 = slot_errors(lo, band_var, mu_s, one_sided)
    pi = jax.nn.sigmoid(lo)[:, None]
    sample = jnp.where((beta_t > 0)[:, None], e1, e0)
    return sample + pi * e1 + (1.0 - pi) * e0 - current_error(beta_t, lo)[:, None]


def make(spec: Spec, sensor: Sensor) -> Policy:
    """NATS-exact over the sensor's one-hot actions (module docstring). Its belief is
    belief(prec, hy, params, clip) -> (lo, rho) and it declares `clip`: the simulator
    keeps the clip evidence and passes it (View.clip)."""
    table, grid = sensor.table, sensor.grid
    view_sum = pyramid.view_sum(grid, table, N_BANDS)
    one_sided = spec.one_sided

    belief_var = sensor.belief_var  # the world's depth-aware variances

    def belief(prec, hy, params: Params, clip=None):
        return posterior(prec, hy, params, clip)

    def decide(key, view: View, params: Params, belief=None):
        lo, _ = posterior(view.prec, view.hy, params, view.clip) if belief is None else belief
        bt = jnp.where(jax.random.bernoulli(key, jax.nn.sigmoid(lo)), params.mu_s, 0.0)
        bt = bt.astype(lo.dtype)
        tab = error_table(
            bt, lo, belief_var(params), params.mu_s, noise_one_sided(one_sided, params)
        )
        L = reward.fixed_sum(current_error(bt, lo)) + view_sum(tab)
        valid = sensor.valid_actions(view.agent, view.pos, params)
        dist = lambda: sensor.travel(view.agent, view.pos, None, params)[0]  # noqa: E731
        return reward.choose_travel(L, dist, valid, params.alpha, params.radius, spec.normalize)

    def estimate(prec, hy, params: Params, belief=None, clip=None):
        lo, _ = posterior(prec, hy, params, clip) if belief is None else belief
        return lo > 0

    return Policy(
        table=table,
        belief=belief,
        decide=decide,
        estimate=estimate,
        belief_var=belief_var,
        sensor=sensor,
        needs="cells",  # the belief reads per-cell sums and clip evidence (one-hot readings)
        clip=True,  # the simulator keeps the clip evidence and passes it
        static_noise_model=True,  # one program per noise model (batch.plan): not traced
        label="NATS-exact",
        color="tab:brown",
    )
