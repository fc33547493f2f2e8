"""The likelihood-ratio estimate (`estimate: llr`): hand-computed log-odds
with the one-sided clip masses, the model's masses, and a small simulation where it
recovers under one-sided noise where model §8's estimate does not."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

import nats_jax
from nats_jax import llr, sbl, world
from nats_jax.simulate import make
from nats_jax.types import Empty

M = 256
PRIOR = -np.log(M - 1)  # -5.5413


def lo_of(readings, one_sided=True, mu_s=1.0):
    """Log-odds of one cell read at (y, s) pairs, through the sufficient statistics."""
    y = jnp.array([r[0] for r in readings])
    w = 1.0 / jnp.array([r[1] for r in readings])
    prec, hy = jnp.sum(w), jnp.sum(w * y)
    clip = jnp.sum(llr.clip_evidence(y, w, mu_s, one_sided))
    return float(llr.log_odds(prec, hy, clip, mu_s, M))


@pytest.mark.parametrize(
    "readings,one_sided,expected",
    [
        # interior: mu_s (2y - mu_s) / (2s), s = 0.02
        ([(0.7, 0.02)], True, PRIOR + 10.0),
        ([(0.3, 0.02)], True, PRIOR - 10.0),
        ([(0.5, 0.02)], True, PRIOR),
        # y = mu_s: only an empty cell reads it (half-normal |n| >= mu_s): -CLIP nats
        ([(1.0, 0.02)], True, PRIOR - 30.0),
        # y = 0: only a target reads it: +CLIP
        ([(0.0, 0.02)], True, PRIOR + 30.0),
        # a clip is overturned only by more than 30 nats of interior evidence:
        # y = 0.95 at s = 0.005 gives 0.9 / 0.01 = 90 nats
        ([(1.0, 0.02), (0.95, 0.005)], True, PRIOR - 30.0 + 90.0),
        ([(0.0, 0.2), (0.6, 0.2), (0.55, 0.45)], True, PRIOR + 30.0 + 0.5 + 0.1 / 0.9),
        # gaussian noise has no clip: y = 1, 0, 1.3, -0.2 are interior readings
        ([(1.0, 0.02)], False, PRIOR + 25.0),
        ([(0.0, 0.02)], False, PRIOR - 25.0),
        ([(1.3, 0.02), (-0.2, 0.02)], False, PRIOR + 40.0 - 35.0),
    ],
)
def test_hand_computed_log_odds(readings, one_sided, expected):
    assert lo_of(readings, one_sided) == pytest.approx(expected, abs=2e-4)


def test_mu_s_scales_the_interior_and_the_clip():
    """mu_s = 2: l(y, s) = 2 (2y - 2) / (2s); y = 2 is the top clip, -CLIP."""
    lo = lo_of([(1.5, 0.1), (2.0, 0.1)], mu_s=2.0)
    assert lo == pytest.approx(PRIOR + 2 * (3 - 2) / 0.2 - 30.0, abs=2e-4)


def test_unread_cells_and_invalid_slots_say_empty():
    w = jnp.array([0.0, 50.0])
    assert float(llr.clip_evidence(jnp.array([0.0, 0.5]), w, 1.0, True)[0]) == 0.0
    params = nats_jax.make_params()
    z = jnp.zeros(M)
    assert not llr.estimate(z, z, z, params).any()


def test_interior_ratio_is_the_one_sided_densities():
    """l(y, s) is log of the half-normal densities 2 phi_s(mu_s - y) / 2 phi_s(y)."""
    for y, s in [(0.1, 0.005), (0.45, 0.05), (0.8, 0.45), (0.99, 1.8)]:
        sd = np.sqrt(s)
        exact = norm.logpdf(1.0 - y, scale=sd) - norm.logpdf(y, scale=sd)
        assert lo_of([(y, s)]) - PRIOR == pytest.approx(exact, rel=1e-5, abs=1e-4)


def test_clip_masses_are_the_worlds():
    """world.observe under one-sided noise: an empty cell reads mu_s with probability
    2 (1 - Phi(mu_s / sd)) and never 0; a target reads 0 with the same probability and
    never mu_s (so a clip decides its cell)."""
    n, s = 200_000, 0.45
    beta = jnp.array([0.0, 1.0])
    cells = jnp.array([0] * 6 + [1] * 6)
    valid, var = jnp.ones(12, bool), jnp.full(12, s)
    keys = jax.random.split(jax.random.PRNGKey(0), n // 6)
    y = np.asarray(jax.vmap(lambda k: world.observe(k, beta, cells, valid, var, 1.0))(keys))
    empty, target = y[:, :6].ravel(), y[:, 6:].ravel()
    mass = 2 * (1 - norm.cdf(1 / np.sqrt(s)))  # 0.136
    se = np.sqrt(mass * (1 - mass) / empty.size)
    assert abs(np.mean(empty == 1.0) - mass) < 4 * se and np.mean(empty == 0.0) == 0
    assert abs(np.mean(target == 0.0) - mass) < 4 * se and np.mean(target == 1.0) == 0


@pytest.fixture(scope="module")
def small_runs():
    """8 x 8, k = 2, J = 2, T = 64, one-sided sigma2 = 0.05, 16 trials, NATS with each
    estimate (same keys)."""
    params = nats_jax.make_params(k=2, sigma2=0.05)
    keys = nats_jax.trial_keys(0, 16)
    out = {}
    for est in ("policy", "llr"):
        env = make(nats_jax.Spec(n1=8, n2=8, J=2, T=64, estimate=est), params)
        out[est] = jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))(keys, params)
    return params, out


def test_llr_recovers_where_design8_does_not(small_runs):
    params, out = small_runs
    s, rec = out["llr"]
    beta = np.asarray(s.beta) > 0
    design8 = np.asarray(sbl.support_estimate(sbl.posterior_diag(*s.sums)[0]))
    full_llr = np.asarray(rec.full)[:, -1]
    # the metric is the estimate of the final pooled statistics
    e = np.asarray(llr.estimate(*s.sums, s.clip, params))
    assert (np.all(e == beta, axis=1) == full_llr).all()
    assert full_llr.mean() >= 0.7 and np.all(design8 == beta, axis=1).mean() <= 0.3


def test_the_option_changes_only_what_is_scored(small_runs):
    _, out = small_runs
    (s0, r0), (s1, r1) = out["policy"], out["llr"]
    for f in ("agent", "action", "time", "travel"):
        np.testing.assert_array_equal(getattr(r0, f), getattr(r1, f), err_msg=f)
    np.testing.assert_array_equal(s0.sums.prec, s1.sums.prec)
    np.testing.assert_array_equal(s0.sums.hy, s1.sums.hy)
    assert isinstance(s0.clip, Empty) and s1.clip.shape == (16, 64)  # kept only for llr
    assert not np.array_equal(r0.full, r1.full)


def test_trace_rebuilds_the_scored_support_from_the_history():
    """The episode trace (render) rebuilds the llr estimate after every measurement from
    the history's clip evidence; it is the support the records scored."""
    from nats_jax.trace import trace_trial

    spec = nats_jax.Spec(n1=6, n2=6, J=2, T=32, estimate="llr")
    tr = trace_trial(spec, nats_jax.make_params(k=2, sigma2=0.1), seed=3)
    np.testing.assert_array_equal(np.all(tr.est == (tr.beta > 0), axis=1), tr.records.full)
    assert (tr.est[0] != tr.est[-1]).any()  # the support changes as the data come in
