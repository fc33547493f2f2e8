"""Moving targets (model §16): OSPA against scipy's assignment, the walk's step counts
against the Poisson law, the prediction kernel against a Monte Carlo of the world's walk,
and move_rate = 0 equal to a static world bit for bit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from nats_jax import config, metrics, motion
from nats_jax.runner import run_cell
from nats_jax.schema import ConfigError
from nats_jax.types import Spec

FIELDS = ("full", "partial", "found", "agent", "action", "time", "travel", "exposure")


def _ospa_scipy(X, Y, c):
    """OSPA of order 1 from scipy's linear_sum_assignment (independent of metrics.ospa)."""
    if len(X) > len(Y):
        X, Y = Y, X
    if len(Y) == 0:
        return 0.0
    if len(X) == 0:
        return c
    D = np.minimum(np.linalg.norm(X[:, None, :] - Y[None, :, :], axis=-1), c)
    r, k = linear_sum_assignment(D)
    return (D[r, k].sum() + c * (len(Y) - len(X))) / len(Y)


def test_ospa_equals_scipy_assignment_incl_empty_sets_and_cutoff():
    rng = np.random.default_rng(1)
    seen_cut = False
    for _ in range(400):
        m, n = rng.integers(0, 8, 2)
        c = float(rng.choice([0.5, 1.0, 3.0, 10.0]))
        X, Y = rng.integers(0, 9, (m, 2)), rng.integers(0, 9, (n, 2))
        got = metrics.ospa(X, Y, c)
        assert got == pytest.approx(_ospa_scipy(X, Y, c), abs=1e-12)
        assert 0.0 <= got <= c
        seen_cut |= m and n and np.linalg.norm(X[0] - Y[0]) > c
    assert seen_cut
    assert metrics.ospa(np.zeros((0, 2)), np.zeros((0, 2)), 3.0) == 0.0
    assert metrics.ospa(np.zeros((0, 2)), np.ones((2, 2)), 3.0) == 3.0
    assert metrics.ospa([[0, 0]], [[0, 4]], 3.0) == 3.0  # the cutoff
    # located: Chebyshev distance 1 (a diagonal neighbour counts, two cells away not)
    assert metrics.located([[0, 0], [5, 5]], [[1, 1]]) == 0.5
    assert metrics.located(np.zeros((0, 2)), [[1, 1]]) == 1.0


def test_step_counts_follow_the_capped_poisson_law():
    """Chi-square over 200000 draws of min(Poisson(mean), cap)."""
    n, cap = 200_000, 3
    for mean in (0.05, 0.7, 2.5):
        draw = jax.jit(motion.step_counts, static_argnums=(1, 3))
        got = np.bincount(np.asarray(draw(jax.random.PRNGKey(3), n, mean, cap)), minlength=cap + 1)
        k = np.arange(cap)
        pmf = np.exp(-mean) * mean**k / np.array([1.0, 1.0, 2.0])
        law = np.append(pmf, 1.0 - pmf.sum())
        assert np.allclose(np.asarray(motion.step_law(mean, cap)), law, atol=1e-6)
        exp = n * law
        stat = ((got - exp) ** 2 / exp).sum()
        assert stat < chi2.ppf(0.999, cap), (mean, got, exp)
    assert not np.any(np.asarray(motion.step_counts(jax.random.PRNGKey(0), 1000, 0.0, cap)))


def _walk_unrolled(key, occ, n1, n2, mean, cap):
    """The walk as it was written before its loop (model §16): `cap` sub-steps unrolled
    in Python, every target's step count by a comparison with the whole CDF."""
    M = n1 * n2
    nbr_np, ok_np = motion.neighbours(n1, n2)
    nbr, ok = jnp.asarray(nbr_np), jnp.asarray(ok_np)
    deg, cum = jnp.sum(ok, axis=-1), jnp.cumsum(ok, axis=-1)
    kc, kd = jax.random.split(key)
    cdf = jnp.cumsum(motion.step_law(mean, cap)[:cap])
    u = jax.random.uniform(kc, (M,), dtype=jnp.asarray(mean).dtype)
    n = jnp.sum(u[:, None] >= cdf[None, :], axis=-1, dtype=jnp.int32)
    cells = jnp.arange(M, dtype=jnp.int32)
    for r in range(cap):
        u = jax.random.uniform(jax.random.fold_in(kd, r), (M,))
        j = jnp.minimum((u * deg).astype(jnp.int32), deg - 1)
        d = jnp.argmax(cum > j[:, None], axis=-1)
        dest = jnp.take_along_axis(nbr, d[:, None], axis=-1)[:, 0]
        mover = occ & (n > r)
        first = jnp.full(M, M, jnp.int32).at[jnp.where(mover, dest, M)].min(cells, mode="drop")
        go = mover & ~occ[dest] & (first[dest] == cells)
        to = jnp.where(go, dest, M)
        occ = (occ & ~go).at[to].set(True, mode="drop")
        n = jnp.where(go, 0, n).at[to].set(n, mode="drop")
    return occ


def test_walk_loop_equals_the_unrolled_sub_steps():
    """The walk's sub-steps are a loop (world.max_steps=50 compiled for 43 s unrolled)
    that stops once no target has steps left: bit for bit the unrolled walk, under vmap
    too (a batch runs until its last trial is done)."""
    n1, n2 = 7, 5
    for cap in (1, 4):
        new = jax.jit(jax.vmap(lambda k, o, m, cap=cap: motion.walk(k, o, n1, n2, m, cap)))
        old = jax.vmap(lambda k, o, m, cap=cap: _walk_unrolled(k, o, n1, n2, m, cap))  # op by op
        keys = jax.random.split(jax.random.PRNGKey(cap), 64)
        occ = jax.random.uniform(jax.random.PRNGKey(9), (64, n1 * n2)) < 0.3
        mean = jnp.tile(jnp.array([0.0, 0.3, 2.0, 15.0]), 16)
        got, want = new(keys, occ, mean), old(keys, occ, mean)
        assert np.array_equal(got, want), cap
        assert np.array_equal(got.sum(axis=1), occ.sum(axis=1))  # no target lost or made


def test_prediction_kernel_matches_monte_carlo_of_the_walk():
    """A lone target's walk on a 4 x 3 grid from a corner and from an edge cell: the
    histogram of 40000 walks against motion.predict of the point mass (4 sigma per cell),
    and two targets never share a cell."""
    n1, n2, cap, mean, N = 4, 3, 3, 1.3, 40_000
    M = n1 * n2
    keys = jax.random.split(jax.random.PRNGKey(5), N)
    walks = jax.jit(
        jax.vmap(lambda k, o, m, cap=cap: motion.walk(k, o, n1, n2, m, cap), (0, None, None))
    )
    for start in (0, 5):
        occ = jnp.zeros(M, bool).at[start].set(True)
        ends = walks(keys, occ, mean)
        freq = np.asarray(ends).mean(axis=0)
        p = np.asarray(motion.predict(jnp.zeros(M).at[start].set(1.0), n1, n2, mean, cap))
        assert p.sum() == pytest.approx(1.0, abs=1e-6)
        sd = np.sqrt(p * (1 - p) / N) + 1e-4
        assert np.all(np.abs(freq - p) < 4 * sd), (start, freq, p)
    two = jnp.zeros(M, bool).at[jnp.array([5, 6])].set(True)
    ends = walks(keys, two, 3.0)
    assert np.all(np.asarray(ends).sum(axis=1) == 2)


def test_move_rate_zero_equals_static_bit_for_bit():
    """rnd (cheap to compile) in async mode: the walk at rate 0 changes no result; at
    rate 0.5 the targets move, k of them on distinct cells."""
    base = dict(n1=6, n2=6, J=2, T=16, policy="rnd")
    params = config.make_params(k=2)
    a = run_cell(Spec(**base), params, 0, 3).records
    walk = Spec(**base, motion="walk")
    b = run_cell(walk, params, 0, 3).records
    for f in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), f)
    c = run_cell(walk, params._replace(move_rate=jnp.asarray(0.5)), 0, 3).records
    truth = np.unpackbits(np.asarray(c.truth), axis=-1)[..., :36]
    assert np.all(truth.sum(-1) == 2) and np.any(np.diff(truth, axis=1))


@pytest.mark.slow
def test_nats_track_at_rate_zero_is_nats_exact_in_sync_mode():
    """The prediction at rate 0 returns the statistics unchanged, and sync rounds walk
    at each completion: nats_track in a walking world at rate 0 equals nats_exact in a
    static one, bit for bit."""
    base = dict(n1=6, n2=6, J=2, T=12, mode="sync")
    params = config.make_params(k=2)
    a = run_cell(Spec(**base, policy="nats_exact"), params, 0, 2).records
    b = run_cell(Spec(**base, policy="nats_track", motion="walk"), params, 0, 2).records
    for f in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), f)


def test_region_sensing_refuses_the_walk_in_one_line():
    """And a move rate in a static world (it would run as if unset)."""
    with pytest.raises(
        ConfigError,
        match=r"move_rate=0.1; allowed: 0.0 \(the default\): nothing in this run reads it; "
        r"read with world.motion=walk",
    ):
        config.build({"world": {"move_rate": 0.1}, "T": 8})
    cfg = {"sensing": {"kind": "region"}, "noise": {"model": "gaussian"}, "sbl": {"gamma0": 1e4}}
    run_ = config.build({**cfg, "T": 8, "grid": {"n1": 8, "n2": 8}})
    with pytest.raises(ConfigError, match="world.motion"):
        config.validate(Spec(**{**run_.spec.__dict__, "motion": "walk"}), run_.params, trials=1)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["async", "sync"])
def test_env_loop_is_the_closed_loop_with_walking_targets(mode):
    """nats_jax.make_env runs the simulator's phases: with walking targets (and
    forgetting) its records equal the closed loop's, the supports included."""
    import nats_jax
    from nats_jax.simulate import trial_keys

    spec = Spec(n1=6, n2=5, J=3, T=9, policy="rnd", mode=mode, motion="walk", forget=4.0)
    params = config.make_params(k=2, latency=0.3, p_drop=0.3, move_rate=0.8)
    env = nats_jax.make_env(spec, params)
    keys = trial_keys(0, 3)

    def loop(key):
        obs, es = env.reset(key, params)

        def body(c, _):
            obs, es = c
            a = env.policy_action(obs, params)
            obs, es, _, done, _ = env.step_env(key, es, a, params)
            return (obs, es), done

        (_, es), _ = jax.lax.scan(body, (obs, es), None, length=spec.T)
        return env.records(es)

    rec = jax.jit(jax.vmap(loop))(keys)
    _, ref = jax.jit(jax.vmap(nats_jax.make(spec, params).rollout, in_axes=(0, None)))(keys, params)
    for f in ref._fields:
        np.testing.assert_array_equal(np.asarray(getattr(rec, f)), np.asarray(getattr(ref, f)), f)
    assert np.any(np.diff(np.unpackbits(np.asarray(ref.truth), axis=-1), axis=1))


@pytest.mark.slow
@pytest.mark.parametrize(
    "policy_name,forget", [("nats_track", None), ("nats", 6.0)], ids=["track", "forget"]
)
def test_aged_received_sums_equal_the_pooled_ones(policy_name, forget):
    """Latency 0, no drops: the agents' received sums, aged (predicted or forgotten) at
    every event as the pooled ones are, give bit-identical records; the walk moves."""
    from nats_jax import simulate
    from nats_jax.simulate import trial_keys

    spec = Spec(n1=7, n2=6, J=3, T=20, policy=policy_name, motion="walk", forget=forget)
    params = config.make_params(k=2, move_rate=0.4)
    runs = []
    for visible in ("pooled", "received"):
        env = simulate.make(spec, visible=visible)
        rec = jax.jit(jax.vmap(lambda k, env=env: env.rollout(k, params)[1]))(trial_keys(4, 4))
        runs.append(jax.tree.map(np.asarray, rec))
    for x, y in zip(*runs):
        np.testing.assert_array_equal(x, y)
    assert np.any(np.diff(np.unpackbits(runs[0].truth, axis=-1), axis=1))
