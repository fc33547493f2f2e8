"""policy=cast (model §15): one imagined step against a hand computation (pyramid and
region statistics), the search's agreement with NATS at depth 1 without cost, its
determinism, and that it never takes an invalid action."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nats_jax import aggregate, make, make_params, metrics
from nats_jax.policies import cast, nats
from nats_jax.sensing import CellStats, pyramid, region
from nats_jax.types import Spec, TeamSpec, View
from nats_jax.world import make_grid, sample_signal


def _hand_L(bt, prec, hy, gamma, cells, band, valid, var):
    """model §4's one-hot L(a) of every action, written out in NumPy."""
    P = 1.0 / gamma + prec
    cur = (bt - hy / P) ** 2
    out = np.full(cells.shape[0], cur.sum())
    for a in range(cells.shape[0]):
        for c, b, ok in zip(cells[a], band[a], valid[a]):
            if ok:
                s = var[b]
                m1 = (hy[c] + bt[c] / s) / (P[c] + 1.0 / s)
                out[a] += (bt[c] - m1) ** 2 + (1.0 / s) / (P[c] + 1.0 / s) ** 2 - cur[c]
    return out


def _hand_prior(L, grid, tab, pos, valid, lam, speed=2.0, sense=1.0):
    """model §15's prior logits of every action for an agent at cell pos (alpha 0):
    -(L/mean(L) + lam dur/mean(dur)) over the valid actions, dur = sense + metres / speed;
    and the durations."""
    dist = np.hypot(*(grid.xy[np.asarray(tab.pos)] - grid.xy[pos]).T)
    dur = sense + dist / speed
    score = L / L[valid].mean() + lam * dur / dur[valid].mean()
    return np.where(valid, -score, -np.inf), dur


def test_one_imagined_pyramid_step_against_a_hand_computation():
    spec = Spec(n1=4, n2=4, J=1, T=8, policy="cast", cast_depth=2)
    grid = make_grid(4, 4, 1.0)
    sensor = pyramid.make(spec, grid)
    m = cast.model(spec, sensor)
    params = make_params(speed=2.0, sense_time=1.0, cost=0.3)
    rng = np.random.default_rng(0)
    prec = np.where(rng.random(16) < 0.5, 200.0, 0.0).astype(np.float32)
    hy = (prec * rng.uniform(0, 0.3, 16)).astype(np.float32)
    view = View(CellStats(jnp.asarray(prec), jnp.asarray(hy)), jnp.int32(5), jnp.int32(0), 0)
    post = sensor.model.posterior(view.prec, view.hy, params)
    bt, node, logits, ok = jax.jit(m.root)(jax.random.PRNGKey(1), view, post, params)
    bt, gamma = np.asarray(bt), np.asarray(post[2], np.float64)
    mu0 = hy / (1.0 / gamma + prec)
    np.testing.assert_allclose(float(node.err), np.sum((bt - mu0) ** 2), rtol=1e-5)
    tab = sensor.table
    var = np.asarray(params.band_var, np.float64)
    L = _hand_L(bt, prec, hy, gamma, tab.cells, tab.band, tab.valid, var)
    valid = np.asarray(tab.any_valid)
    want, dur_all = _hand_prior(L, grid, tab, 5, valid, 0.3)
    acts = np.asarray(node.acts)  # the root's branches: model §15's set of K = 16
    assert m.K == 16 and acts.shape == (16,) and np.all(valid[acts]) and np.all(ok)
    np.testing.assert_allclose(np.asarray(logits), want[acts], rtol=1e-4)
    assert list(acts) == _brute_set(L, dur_all, -want, valid, 16)

    a = 10 * 4 + 0  # stand on cell 10 = (h 2, l 2), look north
    step = jax.jit(m.step)
    r, child, logits1 = step(jax.random.PRNGKey(2), jnp.asarray(bt), post, 0, node, a, params)
    cells, ok, band = tab.cells[a], tab.valid[a], tab.band[a]
    w = np.zeros(16)
    np.add.at(w, cells[ok], 1.0 / var[band[ok]])
    prec1, hy1 = np.asarray(child.stats.prec), np.asarray(child.stats.hy)
    np.testing.assert_allclose(prec1 - prec, w, rtol=1e-5, atol=1e-3)
    read = w > 0
    y = (hy1 - hy)[read] / w[read]
    assert np.all(np.where(bt[read] > 0, y <= 1.0, y >= 0.0))  # one-sided readings under bt
    assert np.all(np.abs(y - bt[read]) < 6 * np.sqrt(var.max()))
    np.testing.assert_array_equal((hy1 - hy)[~read], 0.0)
    mu1 = hy1 / (1.0 / gamma + prec1)  # Gamma held at the root's
    err1 = np.sum((bt - mu1) ** 2)
    dist = np.hypot(*(grid.xy[10] - grid.xy[5]))
    dur = 1.0 + dist / 2.0
    assert int(child.pos) == 10 and int(child.n) == 1
    np.testing.assert_allclose(float(child.time), dur, rtol=1e-6)
    np.testing.assert_allclose(float(child.err), err1, rtol=1e-4)
    np.testing.assert_allclose(float(r), float(node.err) - err1 - 0.3 * dur, rtol=1e-4, atol=1e-5)
    L1 = _hand_L(bt, prec1, hy1, gamma, tab.cells, tab.band, tab.valid, var)
    want1, dur1 = _hand_prior(L1, grid, tab, 10, valid, 0.3)
    np.testing.assert_allclose(np.asarray(logits1), want1[np.asarray(child.acts)], rtol=1e-4)
    assert list(np.asarray(child.acts)) == _brute_set(L1, dur1, -want1, valid, 16)


def test_one_imagined_region_step_against_a_dense_posterior():
    spec = Spec(n1=4, n2=4, J=1, T=6, policy="cast", sensing="region", cast_depth=2)
    grid = make_grid(4, 4, 1.0)
    sensor = region.make(spec, grid)
    m = cast.model(spec, sensor)
    params = make_params(sigma2=0.01, gamma0=1e4, cost=0.0)
    X = region.rows(grid, region.shapes(4, 4))
    R = 6
    acts = np.array([16, 20, 3, 25, 0, 0], np.int32)
    scale = np.array([10.0] * 4 + [0.0, 0.0], np.float32)  # 1/sqrt(sigma2); two unused rows
    beta = np.zeros(16, np.float32)
    beta[[5, 9]] = 1.0
    u = np.where(scale > 0, scale * (X[acts] @ beta + 0.05), 0.0).astype(np.float32)
    stats = region.Stats(region.Rows(jnp.asarray(acts), jnp.asarray(scale)), jnp.asarray(u))
    view = View(stats, jnp.int32(0), jnp.int32(0), 0)
    post = sensor.model.posterior(stats.rows, stats.u, params)
    bt, node, _, _ = jax.jit(m.root)(jax.random.PRNGKey(3), view, post, params)
    a = 18
    r, child, _ = jax.jit(m.step)(jax.random.PRNGKey(4), bt, post, 0, node, a, params)
    rows = child.stats.rows
    assert rows.action.shape == (R + 2,) and int(rows.action[R]) == a
    np.testing.assert_allclose(float(rows.scale[R]), 10.0, rtol=1e-6)
    assert float(rows.scale[R + 1]) == 0.0
    y = float(child.stats.u[R]) / 10.0
    bt = np.asarray(bt, np.float64)
    assert abs(y - X[a] @ bt) < 6 * 0.1  # the reading x_a . beta_t + N(0, sigma2)
    gamma = np.asarray(post.gamma, np.float64)
    Z = np.asarray(X[np.asarray(rows.action)] * np.asarray(rows.scale)[:, None], np.float64)
    V = np.linalg.inv(np.diag(1.0 / gamma) + Z.T @ Z)
    mu1 = V @ Z.T @ np.asarray(child.stats.u, np.float64)
    np.testing.assert_allclose(np.asarray(child.stats.u)[:R], u)
    err1 = np.sum((bt - mu1) ** 2)
    np.testing.assert_allclose(float(child.err), err1, rtol=2e-3, atol=1e-4)
    np.testing.assert_allclose(float(r), float(node.err) - err1, rtol=2e-3, atol=1e-3)


def _views(sensor, params, key, n_max):
    """A random view: k targets, up to n_max readings of random valid actions."""
    M = sensor.grid.M
    valid = jnp.asarray(np.flatnonzero(sensor.table.any_valid), jnp.int32)
    ks, kn, kr = jax.random.split(key, 3)
    beta = sample_signal(ks, M, params.k, params.mu_s)
    n = jax.random.randint(kn, (), 0, n_max + 1)

    def add(st, i):
        ka, km = jax.random.split(jax.random.fold_in(kr, i))
        a = valid[jax.random.randint(ka, (), 0, valid.shape[0])]
        c, band, ok, y = sensor.measure(km, beta, a, params)
        w = jnp.where(ok & (i < n), 1.0 / params.band_var[band], 0.0)
        d = sensor.model.add(c, w, w * y)
        return jax.tree.map(jnp.add, st, d), None

    st, _ = jax.lax.scan(add, sensor.model.empty(jnp.float32), jnp.arange(n_max))
    return View(st, valid[0] // 4, jnp.int32(0), jnp.int32(0))


@pytest.mark.slow
def test_depth_one_without_cost_mostly_chooses_like_nats():
    """Same decision key, so the same Thompson sample: CAST at depth 1 and lambda 0
    re-ranks NATS's 16 best actions by one imagined reading each. Measured: 0.61 of
    200 decisions on 8 x 8, k = 3, 32 simulations; asserted > 0.45.
    The same keys give the same actions twice, all valid."""
    spec = Spec(n1=8, n2=8, J=1, T=8, policy="cast", cast_depth=1, cast_simulations=32)
    sensor = pyramid.make(spec, make_grid(8, 8, 1.0))
    pc, pn = cast.make(spec, sensor), nats.make(spec, sensor)
    params = make_params(k=3, cost=0.0)

    def both(key):
        view = _views(sensor, params, key, 24)
        kd = jax.random.fold_in(key, 7)
        return pc.decide(kd, view, params), pn.decide(kd, view, params)

    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.arange(200))
    run = jax.jit(jax.vmap(both))
    ac, an = (np.asarray(x) for x in run(keys))
    rate = float(np.mean(ac == an))
    print(f"agreement with nats: {rate:.3f}")
    assert rate > 0.45
    assert np.all(sensor.table.any_valid[ac])
    np.testing.assert_array_equal(np.asarray(run(keys)[0]), ac)


@pytest.mark.slow
def test_a_team_search_is_deterministic_and_takes_only_valid_actions():
    """A team (ground and aerial, model §13), async with drops (decisions from the
    received sums; a team runs without latency), travel timing: the same records
    twice; no bad decision flagged (checks.decide: an invalid action of the deciding
    agent is one)."""
    ts = TeamSpec(("ground", "aerial"), (1.0, 1.0), (1.0, 2.0), 2)
    spec = Spec(n1=6, n2=6, J=2, T=12, policy="cast", cast_simulations=8, cast_depth=2, team=ts)
    params = make_params(k=2, speed=2.0, p_drop=0.2, cost=0.3)
    env = make(spec, params)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(5), i))(jnp.arange(3))
    run = jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))
    (s1, r1), (_, r2) = run(keys, params), run(keys, params)
    for x, y in zip(jax.tree.leaves(r1), jax.tree.leaves(r2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert np.all(np.asarray(s1.check) == 0) and np.all(np.asarray(r1.action) >= 0)


@pytest.mark.slow
def test_cast_runs_with_region_sensing_in_sync_rounds_under_a_budget():
    spec = Spec(
        n1=6, n2=6, J=2, T=12, policy="cast", cast_simulations=4, cast_depth=2,
        sensing="region", mode="sync", one_sided=False,
    )  # fmt: skip
    params = make_params(k=2, cost=0.1, sigma2=0.005, gamma0=1e4, speed=2.0, budget=12.0)
    env = make(spec, params)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(6), i))(jnp.arange(2))
    s, rec = jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))(keys, params)
    assert np.all(np.asarray(s.check) == 0) and np.isfinite(np.asarray(rec.partial)).all()
    assert np.asarray(rec.time)[np.asarray(rec.agent) >= 0].max() <= 12.0


def test_the_cost_of_recovery_against_a_hand_count():
    """metrics.cost_until_recovery and recovery_by_time on three trials written out:
    first full recovery at t = 3 and 1.5 (trial 3 never), one metre per record."""
    full = np.array([[0, 0, 1, 1], [0, 1, 1, 1], [0, 0, 0, 0]], bool)
    time = np.array([[1, 2, 3, 4], [0.5, 1.5, 2.5, np.inf], [1, 2, 3, 4.0]])
    travel = np.cumsum(np.ones((3, 4, 2)), axis=1)
    c = metrics.cost_until_recovery(full, time, travel, (0.5,), points=9)  # grid step 0.5
    assert (c["found"], c["trials"]) == (2, 3)
    np.testing.assert_allclose([c["time_mean"], c["metres_mean"]], [2.25, 2.5])
    # mean recovery 1/3 from t = 1.5, 2/3 from t = 3: above 0.5 first at t = 3, when
    # every trial has made 3 records (3 m per agent)
    assert c["time_0.5"] == 3.0 and c["metres_0.5"] == 3.0 and c["time_0.5_early"] == 1.5
    mean, _ = metrics.recovery_by_time(full, time, [0.0, 1.0, 1.5, 3.0, 5.0])
    np.testing.assert_allclose(mean, [0, 0, 1 / 3, 2 / 3, 2 / 3])
    p = metrics.paired_crossing(full, time, full[[1, 0, 2]], time[[1, 0, 2]], 0.5, n_boot=20)
    assert p["diff"] == 0.0 and p["ratio"] == 1.0  # the same trials in another order


def test_a_paired_side_picks_its_cell():
    assert aggregate._side("cast@cost=0.3@alpha=0") == ("cast", {"cost": "0.3", "alpha": "0"})
    assert aggregate._same(0.3, "0.3") and aggregate._same(0.0, "0") and aggregate._same("a", "a")
    assert not aggregate._same(None, "0") and not aggregate._same(1.0, "0.3")
    with pytest.raises(aggregate.AggregateError, match="POLICY@COLUMN=VALUE"):
        aggregate._side("cast@cost")


def _brute_front(L, dur, cand):
    A = len(L)
    return np.array(
        [
            cand[a] and not any(cand[b] and L[b] < L[a] and dur[b] < dur[a] for b in range(A))
            for a in range(A)
        ]
    )


def test_the_pareto_front_against_a_brute_force_search():
    """cast.pareto_front on 200 random (L, dur, candidates), values drawn from a few levels
    so that ties in L and in duration are common, against the O(A^2) definition."""
    rng = np.random.default_rng(0)
    front = jax.jit(cast.pareto_front)
    for i in range(200):  # a few shapes (one compile each), random values
        A = int(rng.choice([1, 2, 3, 8, 39]))
        L = rng.integers(0, 6, A).astype(np.float32) / 3
        dur = rng.integers(0, 5 if i % 2 else 40, A).astype(np.float32) / 2
        cand = rng.random(A) < 0.8
        got = np.asarray(front(jnp.asarray(L), jnp.asarray(dur), jnp.asarray(cand)))
        want = _brute_front(L, dur, cand)
        np.testing.assert_array_equal(got, want, err_msg=f"case {i}")
        # a given order (a `duration_order` row): any order of non-decreasing duration,
        # ties in random order, gives the same front without the sort
        order = np.lexsort((rng.random(A), dur)).astype(np.int32)
        got = np.asarray(front(*map(jnp.asarray, (L, dur, cand, order))))
        np.testing.assert_array_equal(got, want, err_msg=f"case {i}, ordered")


def test_duration_order_sorts_each_cells_actions_by_travel_time():
    """cast.duration_order on the pyramid (8 x 8, 256 actions): each row is a permutation
    of the actions with non-decreasing task duration (`Sensor.travel`) from that cell, at
    several paces (none included)."""
    spec = Spec(n1=8, n2=8, J=2, T=8, policy="cast")
    sensor = pyramid.make(spec, make_grid(8, 8))
    orders = np.asarray(cast.duration_order(sensor, spec.M))
    A = sensor.table.pos.size
    assert orders.shape == (spec.M, A)
    for inv_speed in (0.0, 0.5, 3.0):
        params = make_params(speed=1 / inv_speed if inv_speed else None)
        for pos in range(spec.M):
            _, dur = sensor.travel(jnp.int32(0), jnp.int32(pos), None, params)
            d = np.asarray(dur)[orders[pos]]
            assert sorted(orders[pos]) == list(range(A)) and (np.diff(d) >= 0).all(), pos


def _brute_set(L, dur, score, cand, K):
    """model §15's branch set written out: the front by score, then the r-th best by L and
    the r-th best by score in turn, then the non-candidates (lowest index first)."""
    front = _brute_front(L, dur, cand)
    idx = np.flatnonzero(cand)
    byL = idx[np.argsort(L[idx], kind="stable")]
    byS = idx[np.argsort(score[idx], kind="stable")]
    out = [a for a in byS if front[a]]
    for a, b in zip(byL, byS):
        for c in (a, b):
            if c not in out:
                out.append(c)
    out += list(np.flatnonzero(~cand))
    return out[:K]


def test_the_branch_set_against_a_brute_force_construction():
    """cast.branch_set on random cells: the front first (best score first), then the best
    by L and by the cost-weighted score in turn; it always holds the best candidate by L
    and by score, and NATS's travel choice (reward.choose with alpha), which no candidate
    dominates when the duration grows with the distance."""
    from nats_jax import reward

    rng = np.random.default_rng(1)
    bs = jax.jit(cast.branch_set, static_argnums=4)
    prior, choose = jax.jit(cast.prior_score), jax.jit(reward.choose)
    for i in range(100):  # a few shapes (one compile each), random values
        A = int(rng.choice([8, 23, 59]))
        K = int(rng.choice([k for k in (1, 5, 11) if k <= A]))
        L = rng.gamma(2.0, 1.0, A).astype(np.float32)
        dist = rng.integers(0, 12, A).astype(np.float32)
        dur = (1.0 + dist / 2.0).astype(np.float32)
        cand = rng.random(A) < 0.7
        cand[0] = True
        lam, alpha = float(rng.choice([0.0, 0.3, 1.0])), float(rng.choice([0.0, 0.3]))
        s = prior(*map(jnp.asarray, (L, dist, dur, cand)), alpha, lam)
        got = list(np.asarray(bs(jnp.asarray(L), jnp.asarray(dur), s, jnp.asarray(cand), K)))
        want = _brute_set(L, dur, np.asarray(s), cand, K)
        assert got == want, f"case {i}: {got} {want} K={K}"
        assert len(set(got)) == K
        nats_a = int(choose(jnp.asarray(L), jnp.asarray(dist), jnp.asarray(cand), 0.3))
        assert _brute_front(L, dur, cand)[nats_a], f"case {i}: NATS's choice dominated"
        if _brute_front(L, dur, cand).sum() <= K:
            assert nats_a in got and int(np.argmin(np.where(cand, L, np.inf))) in got


@pytest.mark.slow
def test_the_tuned_nats_action_is_in_the_root_branch_set():
    """On 200 random views of 16 x 16 (k = 5, travel timing: speed 2, sense time 1, the view's
    agent at a random cell), the action NATS takes at alpha = 0.3 is among CAST's 16 root
    branches (same key, so the same Thompson sample; CAST at alpha 0, lambda 0.3).
    Measured: 1.000 with the Pareto set and the cost in the prior (the default); 1.000
    with the 16 best by a prior that carries the cost (cast.branching=prior); 0.295 with
    the 16 best by -L/mean(L) (branching=prior, prior_cost=false: CAST before the Pareto set).
    Asserted: >= 0.95, and the old set's share below 0.6."""
    spec = Spec(n1=16, n2=16, J=1, T=8, policy="cast")
    sensor = pyramid.make(spec, make_grid(16, 16, 1.0))
    params = make_params(k=5, cost=0.3, alpha=0.0, speed=2.0, sense_time=1.0)
    pn = nats.make(spec, sensor)
    base = nats.parts(spec, sensor)
    variants = {"pareto": {}, "prior": {"cast_branching": "prior"}}
    variants["old"] = {"cast_branching": "prior", "cast_prior_cost": False}
    models = [cast.model(dataclasses.replace(spec, **v), sensor) for v in variants.values()]

    def shares(key):
        view = _views(sensor, params, key, 48)
        view = view._replace(pos=jax.random.randint(jax.random.fold_in(key, 3), (), 0, 256))
        kd = jax.random.fold_in(key, 7)
        a = pn.decide(kd, view, params._replace(alpha=jnp.float32(0.3)))
        post = base.belief(*view.stats, params)
        return a, [m.root(kd, view, post, params)[1].acts for m in models]

    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(2), i))(jnp.arange(200))
    a, sets = jax.jit(jax.vmap(shares))(keys)
    a = np.asarray(a)[:, None]
    inside = {n: float(np.mean(np.any(np.asarray(s) == a, axis=1))) for n, s in zip(variants, sets)}
    print("tuned NATS's action in the branch set:", inside)
    assert inside["pareto"] >= 0.95 and inside["old"] < 0.6
