"""Tests for nats_exact (nats_jax/policies/nats_exact.py).

The posterior is checked against a hand computation from the noise densities (scipy)
and a plain full-M EM in NumPy; the per-slot expected MAP error against Monte Carlo of
the world's own readings (`world.observe`); k is shown not to reach the belief; and a
small run recovers under one-sided sigma2 = 0.1 where NATS does not.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

import nats_jax
from nats_jax import llr, world
from nats_jax.policies import nats_exact as ne
from nats_jax.sensing import CellStats, pyramid
from nats_jax.simulate import make
from nats_jax.types import View

M = 30
MU = 1.0
S = np.array([1.0, 4.0, 9.0]) * 0.05  # band variances (sigma2 = 0.05)


def _stats(readings, one_sided, M=M):
    """(prec, hy, clip) float64 (M,) of [(cell, y, band)] as the simulator sums them."""
    prec, hy, clip = np.zeros(M), np.zeros(M), np.zeros(M)
    for c, y, b in readings:
        w = 1.0 / S[b]
        prec[c] += w
        hy[c] += w * y
        clip[c] += float(llr.clip_evidence(jnp.array([y]), jnp.array([w]), MU, one_sided)[0])
    return prec, hy, clip


def _hand_llr(readings, one_sided):
    """log p(readings | target) - log p(readings | empty) from the densities; a clipped
    one-sided reading decides its cell (+-llr.CLIP nats, the module's convention)."""
    out = 0.0
    for _, y, b in readings:
        sd = np.sqrt(S[b])
        if not one_sided:
            out += norm.logpdf(y, MU, sd) - norm.logpdf(y, 0.0, sd)
        elif y >= MU:
            out -= llr.CLIP  # only an empty cell reads mu_s
        elif y <= 0:
            out += llr.CLIP  # only a target reads 0
        else:  # half-normal densities 2 phi(y) (empty) and 2 phi(mu_s - y) (target)
            out += np.log(2 * norm.pdf(MU - y, 0, sd)) - np.log(2 * norm.pdf(y, 0, sd))
    return out


def _em_numpy(E, iters=5000):
    """MAP of rho by the plain EM over all M cells (no read/unread split)."""
    rho = (ne.A0 - 1) / (ne.A0 + ne.B0 - 2)
    for _ in range(iters):
        pi = 1 / (1 + np.exp(-(np.log(rho / (1 - rho)) + E)))
        rho = (pi.sum() + ne.A0 - 1) / (len(E) + ne.A0 + ne.B0 - 2)
    return rho


@pytest.mark.parametrize("one_sided", [True, False])
def test_posterior_of_one_cell_by_hand(one_sided, x64):
    # Cell 3: interior readings in all bands and (one-sided) both clip points; cell 7:
    # interior only; a few other cells with readings so that rho is learned from data.
    if one_sided:
        cell3 = [(3, 0.31, 0), (3, 0.8, 2), (3, 1.0, 1), (3, 0.0, 2), (3, 0.55, 1)]
    else:
        cell3 = [(3, -0.2, 0), (3, 1.3, 2), (3, 0.6, 1), (3, 0.05, 1)]
    rest = [(7, 0.7, 0), (7, 0.9, 1), (11, 0.1, 0), (12, 0.2, 2), (20, 0.95, 0)]
    readings = cell3 + rest
    prec, hy, clip = _stats(readings, one_sided)
    params = nats_jax.make_params(k=5, sigma2=0.05)
    lo, rho = ne.posterior(jnp.array(prec), jnp.array(hy), params, jnp.array(clip))
    E = np.array([_hand_llr([r for r in readings if r[0] == m], one_sided) for m in range(M)])
    np.testing.assert_allclose(np.asarray(lo) - float(np.log(rho / (1 - rho))), E, atol=1e-9)
    rho_hand = _em_numpy(E)
    assert abs(float(rho) - rho_hand) < 1e-6
    lo3 = np.log(rho_hand / (1 - rho_hand)) + E[3]
    np.testing.assert_allclose(float(lo[3]), lo3, atol=1e-5)
    # unread cells: the prior log-odds exactly
    np.testing.assert_allclose(np.asarray(lo)[prec == 0], np.log(rho / (1 - rho)), atol=1e-12)


def test_no_data_gives_the_prior_mode():
    params = nats_jax.make_params()
    lo, rho = ne.posterior(jnp.zeros(M), jnp.zeros(M), params, jnp.zeros(M))
    mode = (ne.A0 - 1) / (ne.A0 + ne.B0 - 2)
    assert abs(float(rho) - mode) < 1e-6
    np.testing.assert_allclose(np.asarray(lo), np.log(mode / (1 - mode)), atol=1e-6)
    assert not np.any(np.asarray(lo) > 0)  # the estimate of no data is empty


def test_k_never_reaches_the_belief():
    """The belief's inputs: its jaxpr does not read k, and changing k changes nothing."""
    rng = np.random.default_rng(0)
    prec = jnp.array(rng.uniform(0, 50, M) * (rng.uniform(size=M) < 0.6), jnp.float32)
    hy = prec * jnp.array(rng.uniform(0, 1, M), jnp.float32)
    clip = jnp.array(rng.choice([0.0, 35.0, -35.0], M), jnp.float32) * (prec > 0)
    spec = nats_jax.Spec(n1=6, n2=5)
    pol = ne.make(spec, pyramid.make(spec, world.make_grid(6, 5)))
    p1 = nats_jax.make_params(k=1, sigma2=0.05)

    def of_k(k):
        return pol.belief(prec, hy, p1._replace(k=k), clip)

    jaxpr = jax.make_jaxpr(of_k)(p1.k).jaxpr
    kvar = jaxpr.invars[0]  # no equation and no output reads it (nested jaxprs included)
    reads = [v for eqn in jaxpr.eqns for v in eqn.invars] + list(jaxpr.outvars)
    assert not any(v is kvar for v in reads)
    view = View(stats=CellStats(prec, hy), pos=jnp.int32(0), agent=jnp.int32(0),
                         count=jnp.int32(0), clip=clip)  # fmt: skip
    key = jax.random.PRNGKey(3)
    run = jax.jit(lambda p: (*pol.belief(prec, hy, p, clip), pol.decide(key, view, p)))
    outs = []
    for k in (0, 1, 5, 29):
        lo, rho, a = run(p1._replace(k=jnp.int32(k)))
        outs.append((np.asarray(lo), float(rho), int(a)))
    for o in outs[1:]:
        np.testing.assert_array_equal(o[0], outs[0][0])
        assert o[1:] == outs[0][1:]


@pytest.mark.parametrize("one_sided", [True, False])
def test_slot_errors_match_monte_carlo(one_sided):
    """e0 / e1 are P(MAP wrong after one reading | beta): compare with N readings drawn by
    world.observe and scored by the exact update (interior llr + clip evidence).
    Tolerance: 6 Monte-Carlo standard errors + 1e-3."""
    lo = jnp.array([-6.0, -2.0, -0.4, 0.0, 0.3, 1.5, 4.0, 35.0, -35.0, 12.0, -1.0, 2.5])
    bt = jnp.array([1, 0, 1, 0, 1, 0, 1, 0, 1, 1, 0, 1], jnp.float32) * MU
    band_var = jnp.array(S, jnp.float32)
    e0, e1 = ne.slot_errors(lo, band_var, MU, one_sided)
    pred = np.where(np.asarray(bt)[:, None] > 0, np.asarray(e1), np.asarray(e0))
    N = 200_000
    n = len(lo)
    cells = jnp.arange(n)
    for b in range(3):
        var = jnp.full(n, S[b], jnp.float32)
        keys = jax.random.split(jax.random.PRNGKey(b), N)
        y = jax.vmap(lambda k, v=var: world.observe(k, bt, cells, cells >= 0, v, MU, one_sided))(
            keys
        )
        w = 1.0 / var
        l_new = lo + MU * w * y - 0.5 * MU**2 * w
        l_new = l_new + jax.vmap(lambda yy, w=w: llr.clip_evidence(yy, w, MU, one_sided))(y)
        err = np.asarray(((l_new > 0) != (bt > 0)).mean(0), np.float64)
        se = np.sqrt(np.maximum(pred[:, b] * (1 - pred[:, b]), 1e-12) / N)
        np.testing.assert_array_less(np.abs(err - pred[:, b]), 6 * se + 1e-3)
    # the tables are not trivial: some errors are neither 0 nor 1
    assert ((pred > 0.05) & (pred < 0.95)).sum() >= 6


def test_error_table_is_sample_plus_belief_error_change():
    """error_table = P(err | beta_t) + pi e1 + (1 - pi) e0 - ([beta_t != MAP] + min(pi,
    1 - pi)), in NumPy from slot_errors; L >= 0 for every action."""
    rng = np.random.default_rng(2)
    lo = jnp.array(rng.normal(0, 4, M), jnp.float32)
    bt = jnp.array(rng.uniform(size=M) < 0.4, jnp.float32)
    band_var = jnp.array(S, jnp.float32)
    e0, e1 = (np.asarray(e, np.float64) for e in ne.slot_errors(lo, band_var, MU, True))
    pi = 1 / (1 + np.exp(-np.asarray(lo, np.float64)))[:, None]
    b, map_ = np.asarray(bt)[:, None] > 0, np.asarray(lo)[:, None] > 0
    cur = (b != map_) + np.where(map_, 1 - pi, pi)
    want = np.where(b, e1, e0) + pi * e1 + (1 - pi) * e0 - cur
    got = np.asarray(ne.error_table(bt, lo, band_var, MU, True))
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert np.all(want + cur >= -1e-6)  # an error after a reading is never negative


def test_the_action_error_is_the_view_sum():
    """L(a) through the policy equals the per-slot closed form summed over each action's
    valid slots (a gather, independent of the stencil sum)."""
    grid = world.make_grid(6, 5)
    table = world.fov_table(grid)
    rng = np.random.default_rng(1)
    lo = jnp.array(rng.normal(0, 3, grid.M), jnp.float32)
    bt = jnp.array(rng.uniform(size=grid.M) < 0.3, jnp.float32)
    band_var = jnp.array(S, jnp.float32)
    tab = np.asarray(ne.error_table(bt, lo, band_var, MU, True))
    view_sum = ne.reward.make_view_sum(table, grid, 3)
    got = np.asarray(view_sum(jnp.array(tab)))
    c, ok, band = np.asarray(table.cells), np.asarray(table.valid), np.asarray(table.band)
    want = np.where(ok, tab[np.minimum(c, grid.M - 1), band], 0.0).sum(1)
    np.testing.assert_allclose(got, want, atol=1e-5)


@pytest.fixture(scope="module")
def high_noise_runs():
    """8 x 8, k = 2, J = 2, T = 96, one-sided sigma2 = 0.1, 16 trials, NATS and
    nats_exact on the same keys, each scored by its own estimate."""
    params = nats_jax.make_params(k=2, sigma2=0.1)
    keys = nats_jax.trial_keys(0, 16)
    out = {}
    for pol in ("nats", "nats_exact"):
        env = make(nats_jax.Spec(n1=8, n2=8, J=2, T=96, policy=pol), params)
        out[pol] = jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))(keys, params)
    return params, out


def test_recovers_under_one_sided_noise_where_nats_does_not(high_noise_runs):
    params, out = high_noise_runs
    full = {p: np.asarray(r.full)[:, -1].mean() for p, (_, r) in out.items()}
    assert full["nats_exact"] >= 0.75 and full["nats"] <= 0.25, full
    # the metric is the policy's own posterior support of the final pooled statistics
    s, rec = out["nats_exact"]
    lo, _ = ne.posterior(s.sums.prec, s.sums.hy, params, s.clip)
    np.testing.assert_array_equal(np.all((lo > 0) == (s.beta > 0), 1), np.asarray(rec.full)[:, -1])


def test_visible_sources_agree():
    """The clip evidence each agent sees is the same from the pooled sums, the received
    sums and the history (latency 0, no drops): identical trajectories."""
    from nats_jax.simulate import Simulator

    spec = nats_jax.Spec(n1=6, n2=5, J=2, T=12, policy="nats_exact")
    params = nats_jax.make_params(k=2, sigma2=0.1)
    key = nats_jax.trial_keys(1, 1)[0]
    recs = []
    for vis in ("pooled", "received", "history"):
        env = make(spec, params, visible=vis)
        recs.append(jax.jit(env.rollout)(key, params)[1])
    for r in recs[1:]:
        np.testing.assert_array_equal(r.action, recs[0].action)
        np.testing.assert_array_equal(r.full, recs[0].full)
    assert Simulator(spec).clip_belief
