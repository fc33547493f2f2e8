"""Event-loop semantics (model §6) on tiny hand-traceable cells, determinism, retracing,
precision (model §9)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nats_jax import programs, runner, simulate
from nats_jax.config import make_params
from nats_jax.policies.nats import sbl_belief, sbl_estimate
from nats_jax.runner import run_cell
from nats_jax.simulate import trial_keys, visible_source
from nats_jax.types import Spec, policy
from nats_jax.world import make_grid, point_table


def probe_policy(spec: Spec):
    """Point-sensing policy whose action index is the number of readings it can see.

    Each point reading adds 1/s0 to the visible precision, so round(sum(prec) * s0) is
    the count of visible measurements; recorded actions then reveal what every
    decision saw.
    """
    grid = make_grid(spec.n1, spec.n2)
    table = point_table(grid)

    def belief_var(params):
        return params.band_var

    def decide(key, view, post, params):
        n = jnp.round(jnp.sum(view.prec) * params.band_var[0]).astype(jnp.int32)
        return jnp.minimum(n, grid.M - 1)

    return policy(table, sbl_belief(spec), decide, sbl_estimate, belief_var)


def run_probe(spec: Spec, params, seed=0, trials=3, visible=None):
    """Runs the probe through the simulator (with its history kept, and the cell's own
    visibility source unless `visible` says otherwise); returns (records, final states)
    as numpy."""
    env = simulate.make(spec, params, policy=probe_policy(spec), keep_history=True, visible=visible)
    state, rec = jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))(trial_keys(seed, trials), params)
    return jax.tree.map(np.asarray, rec), jax.tree.map(np.asarray, state)


def expected_seen(rec, arrival, i, e, now):
    """Independent count: measurements completed by event e that reached agent i by now."""
    return int(np.sum(arrival[: e + 1, i] <= now))


def decisions_from_records(rec_agent, rec_action, J):
    """For each agent, the actions of its completed tasks in order (its decisions 0, 1, ...)."""
    return {j: rec_action[rec_agent == j] for j in range(J)}


def test_async_no_jitter_round_robin():
    """jitter 0: every task lasts 1, ties go to the lowest index: agents complete in order
    0..J-1 at t = 1, then again at t = 2, and each sees everything completed before it."""
    spec = Spec(n1=6, n2=5, J=3, T=9)
    rec, _ = run_probe(spec, make_params(k=2, jitter=0.0), trials=1)
    np.testing.assert_array_equal(rec.agent[0], [0, 1, 2] * 3)
    np.testing.assert_allclose(rec.time[0], [1, 1, 1, 2, 2, 2, 3, 3, 3])
    # Decision 0 of everyone at time 0 sees nothing; the decision after completion e
    # (event index e, 0-based) sees e + 1 readings (latency 0, no drops).
    np.testing.assert_array_equal(rec.action[0], [0, 0, 0, 1, 2, 3, 4, 5, 6])


def test_async_jitter_earliest_finisher_and_visibility():
    """With jitter, the completing agent is always the earliest finisher; with latency 0
    each decision sees every completed measurement."""
    spec = Spec(n1=6, n2=5, J=4, T=20)
    rec, st = run_probe(spec, make_params(k=2, jitter=0.5), trials=4)
    for b in range(4):
        t, ag, act = rec.time[b], rec.agent[b], rec.action[b]
        assert np.all(np.diff(t) >= 0)
        assert len(t) == spec.T
        # Task durations are within [1 - jitter, 1 + jitter].
        for j in range(spec.J):
            tj = np.concatenate([[0.0], t[ag == j]])
            assert np.all((np.diff(tj) >= 0.5 - 1e-6) & (np.diff(tj) <= 1.5 + 1e-6))
        # The agent's n-th task (n >= 1) was chosen at its (n-1)-th completion, event e:
        # it saw e + 1 readings.
        for j in range(spec.J):
            events = np.flatnonzero(ag == j)
            np.testing.assert_array_equal(act[events[1:]], events[:-1] + 1)
            assert act[events[0]] == 0
        # Arrivals: own at completion time, others at the same time (latency 0).
        np.testing.assert_allclose(st.log.arrival[b], np.repeat(t[:, None], spec.J, 1))


def test_async_latency_and_drops():
    """Latency L: others see a measurement at finish + L; drops: never. Each decision's
    count of visible readings is checked against an independent count from arrivals."""
    spec = Spec(n1=6, n2=5, J=3, T=24)
    params = make_params(k=2, jitter=0.3, latency=0.7, p_drop=0.3)
    rec, st = run_probe(spec, params, trials=6)
    n_drop = n_other = 0
    for b in range(6):
        t, ag, act, arr = rec.time[b], rec.agent[b], rec.action[b], st.log.arrival[b]
        for e in range(spec.T):
            i = ag[e]
            assert arr[e, i] == t[e]  # own data at once
            others = np.delete(arr[e], i)
            dropped = np.isinf(others)
            np.testing.assert_allclose(others[~dropped], t[e] + 0.7, rtol=1e-6)
            n_drop += dropped.sum()
            n_other += others.size
        for j in range(spec.J):
            events = np.flatnonzero(ag == j)
            for prev, nxt in zip(events[:-1], events[1:]):
                assert act[nxt] == expected_seen(rec, arr, j, prev, t[prev])
    # Drop frequency: 6*24*2 = 288 Bernoulli(0.3) draws, SE 0.027; 5 SE tolerance.
    assert abs(n_drop / n_other - 0.3) < 5 * np.sqrt(0.3 * 0.7 / n_other)


def test_async_latency_changes_what_is_seen():
    """Hand trace, J = 2, jitter 0, latency 0.5: at t = 1 agent 0 completes and sees only
    its own reading; agent 1 completes at t = 1 and sees only its own too (agent 0's
    arrives at 1.5); at t = 2 each sees its two own readings plus the other's first."""
    spec = Spec(n1=6, n2=5, J=2, T=6)
    rec, _ = run_probe(spec, make_params(k=1, jitter=0.0, latency=0.5), trials=1)
    np.testing.assert_array_equal(rec.agent[0], [0, 1, 0, 1, 0, 1])
    # actions of tasks completed: [decision at t=0] x2, then counts seen at t = 1, 1, 2, 2
    np.testing.assert_array_equal(rec.action[0], [0, 0, 1, 1, 3, 3])


def test_sync_rounds():
    """Sync: all agents finish their round, the round's records come in finish order, and
    every decision of round r sees all r*J readings."""
    spec = Spec(n1=6, n2=5, J=3, T=12, mode="sync")
    rec, _ = run_probe(spec, make_params(k=2, jitter=0.5), trials=3)
    for b in range(3):
        t, ag, act = rec.time[b], rec.agent[b], rec.action[b]
        for r in range(4):
            sl = slice(3 * r, 3 * r + 3)
            assert sorted(ag[sl]) == [0, 1, 2]
            assert np.all(np.diff(t[sl]) >= 0)
            np.testing.assert_array_equal(act[sl], 3 * r)
        # Rounds do not overlap: next round starts after the slowest of the last.
        assert np.all(t[3:6].min() > t[0:3].max())


def test_sync_partial_last_round_and_drops():
    """T not a multiple of J: agents 0..r-1 take the remaining r tasks. With drops, a
    round-end decision sees its own readings plus the others' that were not dropped."""
    spec = Spec(n1=6, n2=5, J=3, T=8, mode="sync")
    rec, st = run_probe(spec, make_params(k=2, jitter=0.5, p_drop=0.5), trials=4)
    for b in range(4):
        ag, act, arr = rec.agent[b], rec.action[b], st.log.arrival[b]
        assert sorted(ag[6:8]) == [0, 1]
        for r in range(1, 3):
            for j in range(3) if r < 2 else range(2):
                e = 3 * r + int(np.flatnonzero(ag[3 * r : 3 * r + 3] == j)[0])
                assert act[e] == np.sum(np.isfinite(arr[: 3 * r, j]))


def test_determinism_and_adding_trials():
    spec = Spec(n1=8, n2=6, J=2, T=16)
    params = make_params(k=2)
    a = run_cell(spec, params, seed=3, trials=3).records
    b = run_cell(spec, params, seed=3, trials=3).records
    c = run_cell(spec, params, seed=3, trials=5).records
    d = run_cell(spec, params, seed=4, trials=3).records
    for x, y, z in zip(a, b, c):
        if x is None:  # a field of moving targets only (Record.truth, est)
            continue
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_array_equal(np.asarray(x), np.asarray(z)[:3])
    assert not np.array_equal(np.asarray(a.action), np.asarray(d.action))


def test_no_retrace_when_numbers_change(caplog):
    """k, sigma2, alpha, radius, a, b, jitter, latency, p_drop, speed, failure rate and the
    number of active agents are traced. Three programs per spec at most, one per
    visibility source (latency 0 without drops / drops / latency > 0); numbers within
    each reuse it. Traces of the event loop are counted by jax itself (log_compiles)."""
    spec = Spec(n1=7, n2=6, J=2, T=8)

    def traces():
        return sum("Finished tracing run_chunk" in r.getMessage() for r in caplog.records)

    with caplog.at_level("WARNING"), jax.log_compiles():
        for base in ({}, {"p_drop": 0.1}, {"latency": 0.1}):
            run_cell(spec, make_params(k=1, **base), seed=0, trials=2)
        assert traces() == 3
        for kw in (
            {"k": 3},
            {"sigma2": 0.02},
            {"alpha": 1.0, "radius": 2.0},
            {"a": 0.2, "b": 0.5},
            {"jitter": 0.1, "latency": 0.3, "p_drop": 0.2},
            {"band_scale": (1.0, 2.0, 3.0)},
            {"p_drop": 0.5},
            {"latency": 2.0},
            {"speed": 2.0, "sense_time": 0.5, "fail_rate": 0.1},
            {"n_agents": 1},
        ):
            run_cell(spec, make_params(**kw), seed=1, trials=2)
        assert traces() == 3
    assert sum(k[0] == spec for k in programs._PROGRAMS) == 3


def test_new_param_shape_compiles_again():
    """A traced parameter of another shape (a longer sim.fail_times) gets its own
    program instead of a shape error from the cached one, alone or batched; each run
    equals its plain run."""
    spec = Spec(n1=6, n2=6, J=3, T=24)
    one, two = make_params(k=1, fail_times=[5.0]), make_params(k=1, fail_times=[5.0, 7.0])
    a = run_cell(spec, one, seed=0, trials=4).records
    b = run_cell(spec, two, seed=0, trials=4).records
    both = runner.run_cells(spec, [one, two], [0, 0], trials=4)
    assert np.any(a.agent != b.agent)  # agent 1 fails in b
    for ref, got in zip((a, b), both):
        for x, y in zip(ref, got.records):
            np.testing.assert_array_equal(x, y)


def test_float64_agrees_with_float32(x64):
    """Trajectories may part on near-ties of the argmax, so agreement is statistical:
    mean partial recovery curves over 48 trials within 0.04 everywhere (SE of a curve
    point here is below 0.01), final full recovery within 0.15."""
    spec = Spec(n1=8, n2=8, J=2, T=40)
    r64 = run_cell(spec, make_params(k=2), seed=0, trials=48).records
    assert np.asarray(r64.partial).dtype == np.float64
    jax.config.update("jax_enable_x64", False)
    r32 = run_cell(spec, make_params(k=2), seed=0, trials=48).records
    assert np.asarray(r32.partial).dtype == np.float32
    p64, p32 = np.asarray(r64.partial).mean(0), np.asarray(r32.partial).mean(0)
    assert np.max(np.abs(p64 - p32)) < 0.04
    f64, f32 = np.asarray(r64.full)[:, -1].mean(), np.asarray(r32.full)[:, -1].mean()
    assert abs(f64 - f32) < 0.15


@pytest.mark.parametrize("mode", ["async", "sync"])
def test_agent_padding_is_exact(mode):
    """J = 3 run in a program padded to 8 agent slots (n_agents = 3) gives the same
    arrays as the unpadded J = 3 program."""
    base = Spec(n1=7, n2=6, J=3, T=14, mode=mode)
    padded = Spec(n1=7, n2=6, J=8, T=14, mode=mode, J_min=3)
    params = make_params(k=2, latency=0.3, p_drop=0.2)
    a = run_cell(base, params, seed=5, trials=4).records
    b = run_cell(padded, params._replace(n_agents=jnp.int32(3)), seed=5, trials=4).records
    for name in ("full", "partial", "agent", "action", "time"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))
    np.testing.assert_array_equal(np.asarray(a.travel), np.asarray(b.travel)[..., :3])
    assert np.all(np.asarray(b.travel)[..., 3:] == 0)


def test_chunked_and_batched_equal_plain():
    """Trial chunks forced by a tiny memory bound, and several cells batched into one
    program (vmap over cells), give the same arrays as one plain run per cell."""
    spec = Spec(n1=7, n2=6, J=2, T=10)
    cells = [
        make_params(k=1, sigma2=0.005, latency=0.4),
        make_params(k=3, sigma2=0.02, latency=0.4, p_drop=0.3),
    ]
    plain = [run_cell(spec, p, seed=s, trials=5).records for p, s in zip(cells, (0, 9))]
    per_trial = runner.bytes_per_trial(spec, cells[0])
    chunked = run_cell(spec, cells[0], seed=0, trials=5, memory_mb=2.5 * per_trial / 2**20)
    batched = runner.run_cells(spec, cells, [0, 9], trials=5)
    for x, y in zip(plain[0], chunked.records):
        np.testing.assert_array_equal(x, y)
    for ref, got in zip(plain, batched):
        for x, y in zip(ref, got.records):
            np.testing.assert_array_equal(x, y)
    # The bound really chunked: programs of 2 trials exist for this spec.
    n_dev = jax.local_device_count()  # chunks are rounded up to whole devices
    assert any(k[0] == spec and k[2] == -(-2 // n_dev) * n_dev for k in programs._PROGRAMS)


def test_cells_with_different_latency_batch_and_equal_plain():
    """Cells with and without latency (and drops) or travel settings can share one
    run_cells call; each runs its own group and gives the arrays of its plain run."""
    spec = Spec(n1=7, n2=6, J=2, T=10)
    cells = [
        make_params(latency=0.0),
        make_params(latency=0.5),
        make_params(p_drop=0.4),
        make_params(latency=0.2, p_drop=0.1),
        make_params(alpha=0.5),
        make_params(alpha=0.5, radius=2.0, k=2),
    ]
    plain = [run_cell(spec, p, seed=3, trials=3).records for p in cells]
    batched = runner.run_cells(spec, cells, [3] * len(cells), trials=3)
    for ref, got in zip(plain, batched):
        for x, y in zip(ref, got.records):
            np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="alpha"):
        programs.stack_params([make_params(), make_params(alpha=1.0)])


@pytest.mark.parametrize("mode", ["async", "sync"])
@pytest.mark.parametrize("policy_name", ["nats", "bints", "rsi"])
def test_shared_posterior_equals_separate_paths(mode, policy_name):
    """Latency 0, no drops: deciding from the pooled posterior (computed once per event
    for the metric and the decision) gives bit-identical records to deciding from the
    agents' received sums, and (async) from sums rebuilt from the history."""
    spec = Spec(n1=8, n2=7, J=3, T=30, mode=mode, policy=policy_name)
    params = make_params(k=3)
    assert visible_source(spec, params) == "pooled"
    sources = ["pooled", "received"] + (["history"] if mode == "async" else [])
    runs = []
    for visible in sources:
        env = simulate.make(spec, visible=visible)
        rec = jax.jit(jax.vmap(lambda k, env=env: env.rollout(k, params)[1]))(trial_keys(4, 6))
        runs.append(jax.tree.map(np.asarray, rec))
    for other in runs[1:]:
        for x, y in zip(runs[0], other):
            np.testing.assert_array_equal(x, y)
    assert len(np.unique(runs[0].action)) > 10  # the trials did something


def test_agent_failures_others_carry_on():
    """J = 3, jitter 0, agent 2 fails at 0.5 (before its first task ends at 1), agent 0
    at 2.5 (its task ending at 3 is lost). Agent 1 carries on until T = 8 measurements."""
    spec = Spec(n1=6, n2=5, J=3, T=8)
    rec, st = run_probe(spec, make_params(k=1, jitter=0.0, fail_times=[2.5, None, 0.5]), trials=2)
    for b in range(2):
        np.testing.assert_array_equal(rec.agent[b], [0, 1, 0, 1, 1, 1, 1, 1])
        np.testing.assert_allclose(rec.time[b], [1, 1, 2, 2, 3, 4, 5, 6])
        # Agent 1's decisions saw every completed measurement (latency 0).
        np.testing.assert_array_equal(rec.action[b][[3, 4, 5, 6, 7]], [2, 4, 5, 6, 7])


def test_all_agents_fail_leaves_empty_events():
    """Both agents fail early: after the last completion the events are empty (agent -1,
    time inf) and the metrics stay those of the data gathered."""
    spec = Spec(n1=6, n2=5, J=2, T=6)
    rec, _ = run_probe(spec, make_params(k=1, jitter=0.0, fail_times=[1.5, 0.5]), trials=2)
    np.testing.assert_array_equal(rec.agent[0], [0, -1, -1, -1, -1, -1])
    assert np.isfinite(rec.time[0][0]) and np.all(np.isinf(rec.time[0][1:]))
    assert np.all(rec.partial[:, 1:] == rec.partial[:, :1])
    assert np.all(np.isfinite(rec.partial))


def test_sampled_failures_with_sync_mode():
    """Exponential failure times (rate 0.3) in sync mode: runs, metrics finite, and no
    agent completes a task after its failure time."""
    spec = Spec(n1=6, n2=5, J=3, T=12, mode="sync")
    rec, st = run_probe(spec, make_params(k=1, jitter=0.5, fail_rate=0.3), trials=8)
    assert np.all(np.isfinite(rec.partial))
    for b in range(8):
        ok = rec.agent[b] >= 0
        assert np.all(rec.time[b][ok] <= st.fail[b][rec.agent[b][ok]])
    assert np.isfinite(st.fail).all() and (st.fail > 0).all()


def test_travel_on_a_hand_traced_path():
    """Point sensing, one agent, 3 x 2 grid of 2 m cells from cell 0: the boustrophedon
    path 0, 1, 2, 5, 4, 3 has legs 0, 2, 2, 2, 2, 2 m. With speed 1 and jitter 0 a task
    takes 1 + leg: completions at 1, 4, 7, 10, 13, 16."""
    spec = Spec(n1=3, n2=2, J=1, T=6, policy="point", cell_size=2.0)
    rec = run_cell(spec, make_params(k=1, jitter=0.0, speed=1.0), seed=0, trials=1).records
    np.testing.assert_array_equal(rec.action[0], [0, 1, 2, 5, 4, 3])
    np.testing.assert_allclose(rec.travel[0, :, 0], [0, 2, 4, 6, 8, 10])
    np.testing.assert_allclose(rec.time[0], [1, 4, 7, 10, 13, 16])


def test_radius_bounds_every_leg():
    """NATS with reward.radius: each move between sensing positions is at most radius
    (open ground, so the agent's own cell always offers a valid action). Without the
    radius the same trials make longer legs."""
    spec = Spec(n1=10, n2=10, J=2, T=40, cell_size=10.0)

    def legs(**kw):
        tr = np.asarray(run_cell(spec, make_params(k=2, **kw), seed=3, trials=6).records.travel)
        return np.diff(tr, axis=1)  # (trials, T-1, J): metres added per completed task

    limited, free = legs(radius=15.0), legs()
    assert limited.max() <= 15.0 + 1e-4
    assert limited.max() > 0  # the agents do move
    assert free.max() > 15.0


def test_same_arrays_whatever_the_batch():
    """A cell run alone, batched with other cells, with its agent axis padded from 3 to 8
    slots, and in chunks of 7 trials gives bit-identical arrays (16 x 16, T = 128, 64
    trials, NATS; one cell with a travel term, whose choice takes means over the
    candidates, is also run in chunks)."""
    spec = Spec(n1=16, n2=16, J=3, T=128)
    padded = Spec(n1=16, n2=16, J=8, T=128)
    cells = [
        make_params(k=3),
        make_params(k=5, sigma2=0.02),
        make_params(k=2, alpha=0.5, jitter=0.3),
    ]
    seeds = [0, 1, 2]
    alone = [run_cell(spec, p, seed=s, trials=64).records for p, s in zip(cells, seeds)]
    batched = runner.run_cells(spec, cells, seeds, trials=64)
    pad = runner.run_cells(
        padded, [p._replace(n_agents=jnp.int32(3)) for p in cells], seeds, trials=64
    )
    per_trial = runner.bytes_per_trial(spec, cells[0])
    chunked = {
        c: run_cell(spec, cells[c], seed=seeds[c], trials=64, memory_mb=7.5 * per_trial / 2**20)
        for c in (0, 2)
    }
    n_dev = jax.local_device_count()  # chunks are rounded up to whole devices
    assert any(k[0] == spec and k[2] == -(-7 // n_dev) * n_dev for k in programs._PROGRAMS)
    for c in range(3):
        for name in ("full", "partial", "found", "agent", "action", "time"):
            ref = np.asarray(getattr(alone[c], name))
            np.testing.assert_array_equal(ref, getattr(batched[c].records, name))
            np.testing.assert_array_equal(ref, getattr(pad[c].records, name))
            if c in chunked:
                np.testing.assert_array_equal(ref, getattr(chunked[c].records, name))
        np.testing.assert_array_equal(alone[c].travel, pad[c].records.travel)
    assert 0 < np.asarray(alone[0].full)[:, -1].mean()  # the cells recover
