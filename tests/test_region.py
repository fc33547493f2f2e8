"""Region sensing (model §11): actions, dense posterior, Thompson draws, reward, config,
and runs through the simulator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nats_jax import config, sbl
from nats_jax.sensing import region
from nats_jax.simulate import Simulator, make, n_steps, trial_keys
from nats_jax.world import make_grid


def _rows(n1, n2, sides=region.SIDES, kind="squares"):
    grid = make_grid(n1, n2, 1.0)
    sq = region.shapes(n1, n2, sides, kind)
    return grid, sq, region.rows(grid, sq)


def _data(X, t, sigma2, seed=0, k=2):
    rng = np.random.default_rng(seed)
    M = X.shape[1]
    beta = np.zeros(M)
    beta[rng.choice(M, k, replace=False)] = 1.0
    Xt = X[rng.integers(0, len(X), t)]
    y = Xt @ beta + rng.normal(0, np.sqrt(sigma2), t)
    return Xt / np.sqrt(sigma2), y / np.sqrt(sigma2)


def test_actions_order_rows_and_positions():
    grid, sq, X = _rows(5, 4, (1, 2, 8))
    assert sq.sizes == ((1, 1), (2, 2))  # 8 does not fit
    assert len(sq.l0) == 20 + 4 * 3
    # side, then h0, then l0
    assert (sq.w[:20] == 1).all() and (sq.h0[:5] == 0).all() and list(sq.l0[:5]) == [0, 1, 2, 3, 4]
    assert np.allclose(np.linalg.norm(X, axis=1), 1.0)
    a = 20 + 1 * 4 + 2  # side 2, h0 = 1, l0 = 2
    assert np.flatnonzero(X[a]).tolist() == [7, 8, 12, 13]
    tab = region.table(grid, (1, 2, 8))
    assert tab.pos[a] == 1 * 5 + 2  # (l0 + (s-1)//2, h0 + (s-1)//2)
    assert (np.sort(tab.cells[a][tab.valid[a]]) == [7, 8, 12, 13]).all()


def test_rectangles_order_rows_and_positions():
    """sensing.shapes=rectangles: every h x w box with h, w in the sides that fit (h <= n2,
    w <= n1), sizes by h then w, each box by h0 then l0; x = 1/sqrt(h w)."""
    grid, sq, X = _rows(5, 4, (1, 2, 5), "rectangles")
    assert sq.sizes == ((1, 1), (1, 2), (1, 5), (2, 1), (2, 2), (2, 5))  # height 5 > n2
    counts = [(4 - h + 1) * (5 - w + 1) for h, w in sq.sizes]
    assert len(sq.l0) == sum(counts)
    assert np.allclose(np.linalg.norm(X, axis=1), 1.0)
    a = sum(counts[:2]) + 1  # the second 1 x 5 box: h0 = 1, l0 = 0
    assert (sq.h[a], sq.w[a], sq.h0[a], sq.l0[a]) == (1, 5, 1, 0)
    assert np.flatnonzero(X[a]).tolist() == [5, 6, 7, 8, 9]
    assert np.allclose(X[a][X[a] > 0], 1 / np.sqrt(5))
    tab = region.table(grid, (1, 2, 5), "rectangles")
    assert tab.cells.shape == (len(sq.l0), 10) and tab.pos[a] == 1 * 5 + 2
    b = sum(counts[:5]) + 2  # a 2 x 5 box, h0 = 2, l0 = 0: agent on (2, 2 + 0)
    assert tab.pos[b] == 2 * 5 + 2 and sorted(tab.cells[b][tab.valid[b]]) == list(range(10, 20))
    sqs = region.squares(5, 4, (1, 2, 5))
    assert (region.rows(grid, sqs) == X[np.isin(np.arange(len(X)), _square_ids(sq))]).all()


def _square_ids(sq):
    return np.flatnonzero(sq.w == sq.h)


@pytest.mark.parametrize(
    "shape,sides,kind",
    [((16, 16), (1, 2, 4, 8), "squares"), ((7, 5), (1, 3, 5), "squares"),
     ((7, 5), (1, 2, 3, 7), "rectangles")],
)  # fmt: skip
def test_box_sums_are_the_rows_product(shape, sides, kind):
    grid, sq, X = _rows(*shape, sides, kind)
    F = np.random.default_rng(1).normal(size=(3, grid.M)).astype(np.float32)
    got = np.asarray(region.box_sums(jnp.asarray(F), *shape, sq.sizes))
    assert np.abs(got - F @ X.T).max() < 1e-5


def _box_data(n1, n2, sides, t, sigma2, seed, kind="squares"):
    """Box rows in float64 (1/sqrt(h w) exact), as (action, scale, Z, u)."""
    grid = make_grid(n1, n2, 1.0)
    sq = region.shapes(n1, n2, sides, kind)
    X = region.rows(grid, sq).astype(np.float64)
    X[X > 0] = 1.0 / np.repeat(np.sqrt(sq.w * sq.h), (X > 0).sum(1))  # in float64
    rng = np.random.default_rng(seed)
    beta = np.zeros(grid.M)
    beta[rng.choice(grid.M, 2, replace=False)] = 1.0
    a = rng.integers(0, len(X), t)
    scale = np.full(t, 1.0 / np.sqrt(sigma2))
    scale[rng.random(t) < 0.2] = 0.0  # rows not seen
    u = (X[a] @ beta + rng.normal(0, np.sqrt(sigma2), t)) * scale
    return region.boxes(grid, sq), a, scale, X[a] * scale[:, None], u


@pytest.mark.parametrize(
    "shape,sides,kind",
    [((8, 8), (1, 2, 4, 8), "squares"), ((7, 5), (1, 3, 5), "squares"),
     ((8, 8), (1, 2, 4, 8), "rectangles"), ((7, 5), (1, 2, 3, 7), "rectangles")],
)  # fmt: skip
def test_box_gram_is_the_dense_product(x64, shape, sides, kind):
    """Z Gamma Z^T from window sums of gamma over the boxes' intersections (the box
    structure; rectangles meet in rectangles) equals the dense product: float64 to
    1e-12, float32 to 1e-6 relative with gamma spread over [1, 1e4] (sums of positive
    terms)."""
    bx, a, scale, Z, _ = _box_data(*shape, sides, 40, 0.1, seed=4, kind=kind)
    gamma = np.random.default_rng(5).uniform(1.0, 1e4, Z.shape[1])
    ref = (Z * gamma) @ Z.T
    for dt, tol in ((jnp.float64, 1e-12), (jnp.float32, 1e-6)):
        got = region.box_gram(bx, jnp.asarray(a), jnp.asarray(scale, dt))(jnp.asarray(gamma, dt))
        assert np.abs(np.asarray(got, np.float64) - ref).max() <= tol * np.abs(ref).max(), dt


@pytest.mark.parametrize("kind", ["squares", "rectangles"])
def test_box_posterior_is_the_dense_one(x64, kind):
    """The posterior with the box-structured E-step against the (M, M) Cholesky form:
    float64 to 1e-7; float32 at gamma0 = 1e4 to 1e-4 in mu (of max(1, |mu|)) and 1e-5
    of gamma in the variance (measured: at most 2.3e-5 and 2.6e-6 at 8 x 8, sigma2 0.005,
    128 readings; the dense float32 form errs alike), gamma to 1e-5 relative (rectangles:
    1e-4, measured 2.0e-5)."""
    for sigma2, t in ((0.005, 128), (1.0, 30)):
        bx, a, scale, Z, u = _box_data(8, 8, region.SIDES, t, sigma2, seed=t, kind=kind)
        mu, cov, gamma = sbl.posterior_dense(
            jnp.asarray(Z.T @ Z), jnp.asarray(Z.T @ u), gamma0=region.GAMMA0
        )
        var = np.diag(np.asarray(cov))
        for dt in (jnp.float64, jnp.float32):
            post = region.posterior_rows(
                jnp.asarray(Z, dt),
                jnp.asarray(u, dt),
                gram=region.box_gram(bx, jnp.asarray(a), jnp.asarray(scale, dt)),
            )
            got = [np.asarray(x, np.float64) for x in (post.mu, post.var, post.gamma)]
            if dt == jnp.float64:
                assert np.allclose(got[0], mu, atol=1e-7, rtol=1e-7)
                assert np.allclose(got[1], var, atol=1e-7, rtol=1e-7)
                assert np.allclose(got[2], gamma, rtol=1e-7)
            else:
                assert np.abs(got[0] - mu).max() <= 1e-4 * max(1.0, np.abs(mu).max())
                assert (np.abs(got[1] - var) <= 1e-5 * np.asarray(gamma)).all()
                assert np.allclose(got[2], gamma, rtol=1e-5 if kind == "squares" else 1e-4)


def test_measurement_space_posterior_is_the_dense_one(x64):
    """Woodbury form vs the (M, M) Cholesky form (sbl.posterior_dense), float64, at the
    paper's gamma0 and the region default."""
    _, _, X = _rows(6, 6)
    posterior = jax.jit(region.posterior_rows)  # gamma0 traced: one compile per shape
    for gamma0 in (1e8, region.GAMMA0):
        for t in (3, 20, 50):  # fewer and more readings than M = 36
            Z, u = _data(X, t, 0.05, seed=t)
            post = posterior(jnp.asarray(Z), jnp.asarray(u), gamma0=gamma0)
            mu, cov, gamma = sbl.posterior_dense(
                jnp.asarray(Z.T @ Z), jnp.asarray(Z.T @ u), gamma0=gamma0
            )
            assert np.allclose(post.mu, mu, atol=1e-7, rtol=1e-6)
            assert np.allclose(post.gamma, gamma, rtol=1e-6)
            assert np.allclose(region.posterior_cov(post), cov, rtol=1e-5, atol=1e-8)


def test_one_hot_rows_give_the_diagonal_posterior():
    """On one-hot rows (side-1 squares) the dense path is the diagonal one (model §11)."""
    _, _, X = _rows(6, 6, (1,))
    Z, u = _data(X, 40, 0.01, seed=3)
    post = region.posterior_rows(jnp.asarray(Z, jnp.float32), jnp.asarray(u, jnp.float32))
    mu, var, gamma = sbl.posterior_diag(
        jnp.asarray((Z * Z).sum(0), jnp.float32),
        jnp.asarray((Z * u[:, None]).sum(0), jnp.float32),
        gamma0=region.GAMMA0,
    )
    assert np.allclose(post.mu, mu, atol=1e-5)
    assert np.allclose(post.var, var, rtol=1e-4, atol=1e-6)
    assert np.allclose(post.gamma, gamma, rtol=1e-4)


def test_float32_agrees_with_float64(x64):
    _, _, X = _rows(8, 8)
    outs = {}
    posterior = jax.jit(region.posterior_rows)  # one compile per shape and dtype
    for dt in (np.float64, np.float32):
        for sigma2 in (0.005, 1.0):
            for t in (10, 60, 128):
                Z, u = _data(X, t, sigma2, seed=t)
                p = posterior(jnp.asarray(Z, dt), jnp.asarray(u, dt))
                outs[dt, sigma2, t] = np.asarray(p.mu, np.float64)
    for (dt, sigma2, t), mu in outs.items():
        if dt is np.float32:
            ref = outs[np.float64, sigma2, t]
            assert np.abs(mu - ref).max() < 1e-3 * max(1.0, np.abs(ref).max()), (sigma2, t)
            assert (sbl.support_estimate(mu) == sbl.support_estimate(ref)).all()


def test_thompson_draws_have_the_posterior_mean_and_covariance():
    _, _, X = _rows(4, 4)
    Z, u = _data(X, 10, 0.1, seed=5)
    post = region.posterior_rows(jnp.asarray(Z, jnp.float32), jnp.asarray(u, jnp.float32))
    n = 40000
    draws = np.asarray(
        jax.vmap(lambda k: region.thompson_rows(k, post))(
            jax.random.split(jax.random.PRNGKey(0), n)
        )
    )
    V = np.asarray(region.posterior_cov(post))
    sd = np.sqrt(np.diag(V))
    # mean: 5 standard errors; covariance: 0.05 in correlation units (SE ~ 0.005)
    assert (np.abs(draws.mean(0) - post.mu) < 5 * sd / np.sqrt(n)).all()
    C = np.cov(draws.T)
    assert np.abs((C - V) / np.outer(sd, sd)).max() < 0.05


def test_reward_matches_monte_carlo():
    """L(a) = E_y ||beta_t - mu'(y)||^2 with y ~ N(x_a . beta_t, sigma2) and mu' the
    posterior mean after that reading (gamma fixed), estimated by sampling."""
    n1 = n2 = 4
    grid, sq, X = _rows(n1, n2)
    sigma2 = 0.2
    Z, u = _data(X, 6, sigma2, seed=7)
    post = region.posterior_rows(jnp.asarray(Z, jnp.float32), jnp.asarray(u, jnp.float32))
    bt = np.asarray(sbl.binarize(region.thompson_rows(jax.random.PRNGKey(1), post), 1.0))
    L = np.asarray(
        region.expected_error(
            jnp.asarray(bt),
            post,
            sigma2,
            lambda F: region.box_sums(F, n1, n2, sq.sizes),
            jnp.asarray(X),
        )
    )
    V = np.asarray(region.posterior_cov(post), np.float64)
    mu = np.asarray(post.mu, np.float64)
    rng = np.random.default_rng(0)
    for a in (0, 5, 16, 22, len(X) - 1):
        x = X[a].astype(np.float64)
        y = x @ bt + rng.normal(0, np.sqrt(sigma2), 200000)
        v = V @ x
        g = sigma2 + x @ v
        mu_new = mu[None] + np.outer(y - x @ mu, v / g)  # rank-one update of the mean
        err = ((bt[None] - mu_new) ** 2).sum(1)
        assert abs(err.mean() - L[a]) < 5 * err.std() / np.sqrt(err.size) + 1e-4 * L[a], a


def _build(**kw):
    cfg = {
        "grid": {"n1": 6, "n2": 6},
        "T": 24,
        "trials": 8,
        "k": 1,
        "sensing": {"kind": "region", "sides": [1, 2, 4, 8]},
        "noise": {"model": "gaussian", "sigma2": 0.01},
        "sbl": {"gamma0": 1e4},
    }
    for key, v in kw.items():
        node = cfg
        *path, last = key.split(".")
        for p in path:
            node = node.setdefault(p, {})
        node[last] = v
    return config.build(cfg)


@pytest.mark.parametrize(
    "kw,key",
    [
        ({"noise.model": "one_sided"}, "noise.model"),
        ({"sensing.sides": [7, 9]}, "sensing.sides"),
        ({"sensing.sides": [0]}, "sensing.sides"),
        ({"policy.name": "bints"}, "policy"),
        ({"sbl.gamma0": 1e8}, "sbl.gamma0"),
        ({"noise.sigma2": 0.001}, "noise.sigma2"),
        ({"sensing.shapes": "circles"}, "sensing.shapes"),
        # No side-1 squares: no single-cell actions, which the point policy refuses.
        (
            {"policy.name": "point", "sensing.shapes": "rectangles", "sensing.sides": [2, 4]},
            "policy",
        ),
        ({"policy.name": "point", "sensing.sides": [2, 4]}, "policy"),
        ({"sensing.kind": "cones"}, "sensing.kind"),
        ({"estimate": "llr"}, "estimate"),
    ],
)
def test_bad_region_configs_are_refused(kw, key):
    with pytest.raises(config.ConfigError) as e:
        _build(**kw)
    assert e.value.key == key and "\n" not in str(e.value)


def _rollout(run, visible=None):
    env = make(run.spec, run.params, visible=visible)
    keys = trial_keys(0, run.trials)
    return jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))(keys, run.params)[1]


def test_region_visible_sources_agree():
    """The pooled posterior and the history by arrival time (what latency or drops use)
    give the same records."""
    run = _build()
    pooled = _rollout(run, "pooled")
    assert (np.asarray(pooled.found) <= 1).all()
    history = _rollout(run, "history")
    for a, b in zip(pooled, history):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_region_point_sweep_recovers():
    """Point senses every side-1 square once in M = 36 readings; with sigma2 = 0.01 the
    posterior then declares the target (a reading of 1 vs noise 0.1): the belief, the
    readings and the metric fit together."""
    rec = _rollout(_build(**{"policy.name": "point", "T": 36, "J": 1}))
    assert np.asarray(rec.full)[:, -1].mean() >= 0.85
    assert sorted(np.asarray(rec.action)[0].tolist()) == list(range(36))


def test_region_rnd_runs():
    rec = _rollout(_build(**{"policy.name": "rnd"}))
    assert rec.full.shape == (8, 24) and (np.asarray(rec.action) >= 0).all()


def test_region_latency_drops_and_failures_run():
    """Region cells with latency, drops and failures give finite records (sync mode with
    drops: tests/test_env.py's region cases)."""
    for kw in (
        {"sim.latency": 0.7},
        {"sim.p_drop": 0.3},
        {"sim.fail_times": [3.0]},
    ):
        run = _build(**kw)
        from nats_jax.simulate import visible_source

        rec = _rollout(run, visible_source(run.spec, run.params))
        assert np.isfinite(np.asarray(rec.partial)).all(), kw
        assert (np.asarray(rec.found) <= 1).all()


@pytest.mark.parametrize("n", [5, 16, 48, 100, 128])
def test_inverse_cholesky_is_the_inverse_factor(x64, n):
    """W = L^-1 of K's lower Cholesky factor, by halves with looped leaves (float64 to
    1e-10 of numpy's; float32: W K W^T = I to 1e-5 at condition numbers up to ~1e6)."""
    rng = np.random.default_rng(n)
    Y = rng.normal(size=(3, n, 2 * n)) * np.sqrt(rng.uniform(1, 1e4, (3, 1, 2 * n)))
    K = np.eye(n) + Y @ Y.swapaxes(-1, -2) / (2 * n)
    ref = np.linalg.inv(np.linalg.cholesky(K))
    factor = jax.jit(region.inverse_cholesky)
    W = np.asarray(factor(jnp.asarray(K)))
    assert np.abs(W - ref).max() <= 1e-10 * np.abs(ref).max()
    assert np.allclose(np.triu(W, 1), 0.0)
    W32 = np.asarray(factor(jnp.asarray(K, jnp.float32)), np.float64)
    assert np.abs(W32 @ K @ W32.swapaxes(-1, -2) - np.eye(n)).max() < 1e-5


def test_inverse_cholesky_traces_one_block_per_level():
    """Equal halves share one traced block (a scan of two steps): a 128-row factor holds
    one leaf loop and 4 levels, not 16 leaves and 15 products, so its program does not
    grow with the number of blocks (lowering only)."""
    text = jax.jit(region.inverse_cholesky).lower(jnp.eye(128)).as_text()
    loops = text.count("stablehlo.while")
    assert loops == 5, loops  # 4 two-step scans and the leaf's fori_loop
    text = jax.jit(region.inverse_cholesky).lower(jnp.eye(100)).as_text()
    loops = text.count("stablehlo.while")  # 100 -> 50 -> 25, then unequal halves:
    assert loops == 6, loops  # 2 scans, 12's scan and leaf, 13's two leaves (was 16)


@pytest.mark.parametrize("kind", ["squares", "rectangles"])
def test_ig_quad_forms_and_reward_are_the_dense_ones(x64, kind):
    """x_a . V x_a of every box by window sums equals the dense V's (float64, 1e-9), and
    the reward L(a) (`expected_error`) model §11's formula with the dense V (1e-7)."""
    grid, sq, X = _rows(6, 5, (1, 2, 3, 5), kind)
    X = X.astype(np.float64)
    X[X > 0] = 1.0 / np.repeat(np.sqrt(sq.w * sq.h), (X > 0).sum(1))
    Z, u = _data(X, 12, 0.5, seed=2)
    post = region.posterior_rows(jnp.asarray(Z), jnp.asarray(u))
    box = lambda F: region.box_sums(F, 6, 5, sq.sizes)  # noqa: E731
    q = np.asarray(region.quad_forms(post, box(post.D), jnp.asarray(X)))
    V = np.asarray(region.posterior_cov(post))
    ref = np.einsum("am,mn,an->a", X, V, X)
    assert np.abs(q - ref).max() <= 1e-9 * ref.max()
    bt = np.zeros(grid.M)
    bt[[3, 17]] = 1.0
    L = np.asarray(region.expected_error(jnp.asarray(bt), post, 0.5, box, jnp.asarray(X)))
    r = bt - np.asarray(post.mu)
    v = X @ V  # (A, M): V x_a
    g = 0.5 + q
    xr = X @ r
    dense = ((r[None] - v * (xr / g)[:, None]) ** 2).sum(1) + 0.5 * (v * v).sum(1) / g**2
    assert np.abs(L - dense).max() <= 1e-7 * np.abs(dense).max()


def test_ig_runs_deterministically():
    """IG under region sensing (the square with the largest 0.5 log(1 + x.V.x / sigma2))
    opens every trial alike."""
    rec = _rollout(_build(**{"policy.name": "ig"}))
    first = np.asarray(rec.action)[:, 0]
    assert (first == first[0]).all()  # deterministic: every trial opens alike
    assert np.isfinite(np.asarray(rec.partial)).all()


@pytest.mark.parametrize("box", [False, True])
def test_region_trials_do_not_depend_on_the_sweep(monkeypatch, box):
    """The runner's region chunks (one cell at a time, REGION_CHUNK trials): a trial's
    arrays are the same with another cell beside it and with more trials (its float32
    matrix products round by the batch shape: a plain vmap over 8 and over 32 trials
    made different decisions in an 8 x 8 run); box: K from box sums (`box_gram`, here
    forced on 6 x 6; another T, so another compiled program)."""
    from nats_jax import runner

    if box:
        monkeypatch.setattr(region, "BOX_CELLS", 1)
    run = _build(**{"T": 20 if box else 16, "k": 2, "noise.sigma2": 0.5})
    other = run.params._replace(k=run.params.k * 0 + 1)
    two = runner.run_cells(run.spec, [run.params, other], [0, 1], 40)
    alone = runner.run_cells(run.spec, [run.params], [0], 70)[0].records
    fewer = runner.run_cells(run.spec, [other], [1], 33)[0].records
    for a, b in zip(two[0].records, alone):
        if a is None:  # a field of moving targets only (Record.truth, est)
            continue
        np.testing.assert_array_equal(a, b[:40])
    for a, b in zip(two[1].records, fewer):
        if a is not None:
            np.testing.assert_array_equal(a[:33], b)


def test_one_posterior_per_event_where_the_agent_sees_all(monkeypatch):
    """Latency 0 without drops (visible="pooled"): the metric's posterior is the
    decision's, one posterior per traced event; reading the history by arrival time
    (latency) needs a second one for the deciding agent."""
    calls = []
    dense = region.posterior_rows

    def counted(*a, **kw):
        calls.append(1)
        return dense(*a, **kw)

    monkeypatch.setattr(region, "posterior_rows", counted)
    run = _build()
    counts = {}
    for visible in ("pooled", "history"):
        calls.clear()
        env = make(run.spec, run.params, visible=visible)
        jax.eval_shape(env.rollout, trial_keys(0, 1)[0], run.params)
        counts[visible] = len(calls)
    # One trace of the step per run of steps with the same row count (row buckets). In
    # each, pooled: the event's posterior, which the decision reuses; history: that one
    # and the deciding agent's own. Beside them, in both: one per new row count (the
    # pooled data carried onto it, Core.repool) and two shape-only traces of the first
    # event (the first Point's shapes, make's state check).
    segs = len(Simulator(run.spec, visible="pooled").segments(0, n_steps(run.spec)))
    assert segs > 1 and counts["history"] - counts["pooled"] == segs, counts
    assert counts["pooled"] == segs + (segs - 1) + 2, counts


def test_region_32x32_runs_end_to_end():
    """32 x 32 (M = 1,024) with sides [1, 2, 4, 8, 16] (3,740 squares), tiny T."""
    run = _build(**{"grid.n1": 32, "grid.n2": 32, "sensing.sides": [1, 2, 4, 8, 16], "T": 6})
    run = run._replace(trials=2)
    rec = _rollout(run)
    assert rec.full.shape == (2, 6) and np.isfinite(np.asarray(rec.partial)).all()
    assert (np.asarray(rec.action) >= 0).all() and (np.asarray(rec.action) < 3740).all()


def _hot_spots(X, sq, R, sigma2, seed):
    """R readings piled on a few cells: every side-1 and side-2 square over a random
    cell, four at a time (repeated and nested rows, K's condition ~1e8 at gamma = 1e4)."""
    rng = np.random.default_rng(seed)
    acts = []
    while len(acts) < R:
        l, h = rng.integers(0, 7, 2)
        over = (sq.l0 <= l) & (sq.l0 + sq.w > l) & (sq.h0 <= h) & (sq.h0 + sq.h > h)
        acts += list(rng.choice(np.where(over & (sq.w <= 2))[0], 4))
    a = np.array(acts[:R])
    beta = np.zeros(X.shape[1])
    beta[rng.choice(X.shape[1], 3, replace=False)] = 1.0
    y = X[a] @ beta + np.sqrt(sigma2) * rng.normal(size=R)
    return X[a] / np.sqrt(sigma2), y / np.sqrt(sigma2)


def test_float32_factor_survives_an_ill_conditioned_k(x64, monkeypatch):
    """K = I + Z Gamma Z^T with sigma2 = 0.001, gamma = 1e4 and repeated, nested rows:
    float32 Schur complements of `inverse_cholesky` lose positivity (with LAPACK's
    Cholesky and triangular solve at the leaves, the posterior is NaN); the leaves'
    rule for pivots below 1 (`_leaf_inverse`) keeps W finite and the float32 posterior
    matches float64 (mu to 1e-4, var to 1e-4 absolute, the same support estimate)."""
    from jax.scipy.linalg import solve_triangular

    def lapack_leaf(S):
        eye = jnp.broadcast_to(jnp.eye(S.shape[-1], dtype=S.dtype), S.shape)
        return solve_triangular(jnp.linalg.cholesky(S), eye, lower=True)

    _, sq, X = _rows(8, 8)
    f32 = jnp.float32
    # One compile per dtype and leaf: two functions, as jit's traces are cached by the
    # function (each keeps the leaf it was traced with).
    posterior = jax.jit(region.posterior_rows)
    plain_posterior = jax.jit(lambda Z, u: region.posterior_rows(Z, u))
    factor = jax.jit(region.inverse_cholesky)
    for seed in range(4):
        Z, u = _hot_spots(X, sq, 64, 0.001, seed)
        K = np.eye(64) + 1e4 * Z @ Z.T
        with monkeypatch.context() as m:  # LAPACK's leaves break down
            m.setattr(region, "_leaf_inverse", lapack_leaf)
            plain = plain_posterior(jnp.asarray(Z, f32), jnp.asarray(u, f32))
            assert not np.isfinite(np.asarray(plain.mu)).all(), seed
        W = np.asarray(factor(jnp.asarray(K, f32)), np.float64)
        assert np.isfinite(W).all()
        ref = posterior(jnp.asarray(Z), jnp.asarray(u))
        p = posterior(jnp.asarray(Z, f32), jnp.asarray(u, f32))
        assert all(np.isfinite(np.asarray(x)).all() for x in p), seed
        assert np.abs(np.asarray(p.mu) - np.asarray(ref.mu)).max() < 1e-4, seed
        assert np.abs(np.asarray(p.var) - np.asarray(ref.var)).max() < 1e-4, seed
        assert (sbl.support_estimate(p.mu) == sbl.support_estimate(ref.mu)).all()


def test_region_rectangles_run_end_to_end():
    """sensing.shapes=rectangles through the simulator (NATS, 6 x 6): finite results, and
    the team senses rectangles that are not squares."""
    run = _build(**{"sensing.shapes": "rectangles", "T": 16, "trials": 4})
    env = make(run.spec, run.params)
    sq = region.rectangles(6, 6, region.SIDES)
    assert env.sensor.table.cells.shape[0] == len(sq.l0)
    rec = _rollout(run)
    assert np.isfinite(np.asarray(rec.partial)).all()
    a = np.asarray(rec.action).ravel()
    assert (sq.w[a] != sq.h[a]).any()
