"""The open loop (model §14): `make_env` with jit and vmap over trials; a loop of the
policy's decisions and `step_env` gives `nats_jax.make`'s records bit for bit; done
exactly when T measurements complete; an episode's return is k - mistakes - cost."""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hydra import compose, initialize_config_module

import nats_jax
from nats_jax import config
from nats_jax.config import make_params
from nats_jax.env import make_env
from nats_jax.schema import ConfigError
from nats_jax.simulate import trial_keys
from nats_jax.types import Spec

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLES = os.path.join(HERE, "..", "examples")
REGION = dict(gamma0=100.0, sigma2=0.01)  # float32 region cells (config's rule)


def _build(overrides):
    with initialize_config_module("nats_jax.conf", version_base=None):
        run = config.build(compose("config", overrides=overrides))
    return run.spec, run.params


def _team(mode):
    ov = ["team=ground_aerial", "grid.n1=6", "grid.n2=6", "T=10", "k=2", "sim.p_drop=0.2"]
    return _build(ov + [f"sim.mode={mode}"] + (["sim.latency=0.2"] if mode == "sync" else []))


def decisions(spec):
    """Steps of a trial through the environment: T decisions (async), or a round's
    decisions each step, ceil(T / J) rounds (sync)."""
    return spec.T if spec.mode == "async" else -(-spec.T // spec.J)


def policy_loop(env, key, params):
    """The closed loop written as a plain loop over the environment: the policy's
    decisions, one step each (sync: a round's, one joint step)."""
    obs, es = env.reset(key, params)

    def body(c, _):
        obs, es = c
        obs, es, _, done, _ = env.step_env(key, es, env.policy_action(obs, params), params)
        return (obs, es), done

    (_, es), done = jax.lax.scan(body, (obs, es), None, length=decisions(env.spec))
    return env.records(es), done


def random_loop(env, key, params):
    """Uniform valid actions; returns (records, dones, rewards, durations, obs.t)."""
    obs, es = env.reset(key, params)

    def body(c, k):
        obs, es = c
        a = jax.random.categorical(k, jnp.where(obs.action_mask, 0.0, -jnp.inf))
        obs, es, r, done, info = env.step_env(k, es, a, params)
        return (obs, es), (done, r, info["duration"], obs.t)

    ks = jax.random.split(jax.random.fold_in(key, 7), decisions(env.spec))
    (_, es), out = jax.lax.scan(body, (obs, es), ks)
    return (env.records(es), *out)


def _same_as_closed_loop(spec, params, trials=3):
    env = make_env(spec, params)
    keys = trial_keys(0, trials)
    rec, done = jax.jit(jax.vmap(lambda k: policy_loop(env, k, params)))(keys)
    _, ref = jax.jit(jax.vmap(nats_jax.make(spec, params).rollout, in_axes=(0, None)))(keys, params)
    for f in ref._fields:
        np.testing.assert_array_equal(np.asarray(getattr(rec, f)), np.asarray(getattr(ref, f)), f)
    done = np.asarray(done)  # done exactly at the last decision
    assert (done[:, -1]).all() and not done[:, :-1].any()


POLICIES = ["bints", "ig", "nats", "nats_exact", "nats_flat", "point", "rnd", "rsi", "star"]
# Both modes run one code path (`Simulator.advance`; they differ only in which
# completions a step takes and who then decides), and no policy knows the mode: nats and
# rnd run in both, every other policy in one, alternating. The environment's step is the
# closed loop's (`simulate.core`), so what a policy changes in it is the path its belief
# takes: the sensor's posterior (nats, rnd), a belief of its own (bints), one that reads
# the clip evidence (nats_exact), a table of its own (point). A policy that differs from
# nats only inside its decision (ig, nats_flat, rsi, star) runs under NATS_JAX_FULL=1,
# which also runs the other mode of each (each case compiles two programs, ~30 s on 2
# cores).
FULL = os.environ.get("NATS_JAX_FULL") == "1"
_OTHER = pytest.mark.skipif(not FULL, reason="the policy's other mode: NATS_JAX_FULL=1 runs it")
_DECISION = pytest.mark.skipif(
    not FULL, reason="differs from nats only in its decision: NATS_JAX_FULL=1 runs it"
)


def _cases(names, both=("nats", "rnd"), marks=None, decision=()):
    """(name, mode) cases: `both` in each mode, the others alternating (the other mode
    under NATS_JAX_FULL=1), `decision` in neither unless NATS_JAX_FULL=1; marks: extra
    marks per name."""
    out = []
    for i, name in enumerate(names):
        for j, mode in enumerate(("async", "sync")):
            m = list((marks or {}).get(name, ()))
            if name not in both and j != i % 2:
                m.append(_OTHER)
            if name in decision:
                m.append(_DECISION)
            out.append(pytest.param(name, mode, marks=m, id=f"{name}-{mode}"))
    return out


@pytest.mark.parametrize(
    ("name", "mode"), _cases(POLICIES, decision=("ig", "nats_flat", "rsi", "star"))
)
def test_policy_loop_is_the_closed_loop_pyramid(name, mode):
    """Every built-in policy, async with latency and drops, sync with drops (sync waits
    for the round's data, so latency only shifts its times: also on)."""
    spec = Spec(n1=6, n2=5, J=3, T=9, policy=name, mode=mode)
    _same_as_closed_loop(spec, make_params(k=2, latency=0.3, p_drop=0.3, jitter=0.5))


@pytest.mark.parametrize(
    ("name", "mode"), _cases(["nats", "rnd", "ig", "point"], both=("nats",), decision=("ig",))
)
def test_policy_loop_is_the_closed_loop_region(name, mode):
    spec = Spec(n1=6, n2=6, J=2, T=10, policy=name, mode=mode, sensing="region", one_sided=False)
    _same_as_closed_loop(spec, make_params(k=2, p_drop=0.3, **REGION))


@pytest.mark.parametrize(
    ("name", "mode"), _cases(["nats", "rnd", "star"], both=("nats",), decision=("star",))
)
def test_policy_loop_is_the_closed_loop_team(name, mode):
    spec, params = _team(mode)
    spec = Spec(**{**spec.__dict__, "policy": name})
    _same_as_closed_loop(spec, params)


def test_policy_loop_with_pooled_data_and_no_latency():
    """The pooled variant (the decision reuses the metric's posterior)."""
    _same_as_closed_loop(Spec(n1=6, n2=5, J=3, T=9, policy="nats"), make_params(k=2))
    _same_as_closed_loop(Spec(n1=6, n2=5, J=3, T=9, policy="nats", mode="sync"), make_params(k=2))


def _cells():
    sys.path.insert(0, EXAMPLES)
    yield "pyramid", Spec(n1=6, n2=5, J=3, T=12, policy="rnd"), make_params(k=2, latency=0.2)
    yield (
        "region",
        Spec(n1=6, n2=6, J=2, T=10, policy="rnd", sensing="region", one_sided=False),
        make_params(k=2, **REGION),
    )
    yield "team", *_team("async")
    yield (
        "disc",
        Spec(n1=6, n2=6, J=2, T=10, policy="rnd", sensing="disc_sensor"),
        make_params(k=2),
    )


@pytest.mark.parametrize("mode", ["async", "sync"])
def test_jit_vmap_done_and_return(mode):
    """Random valid actions through jit(vmap(...)) for pyramid, region, a team and the disc
    example sensor: done exactly when the T-th measurement completes, every record a
    completion, and the return k - final mistakes (from the records) - cost x durations."""
    cost = 0.05
    for name, spec, params in _cells():
        spec = Spec(**{**spec.__dict__, "mode": mode})
        if spec.team is not None and mode == "sync":
            spec, params = _team("sync")
        env = make_env(spec, params, cost=cost)
        rec, done, r, dur, t = jax.jit(jax.vmap(lambda k, e=env, p=params: random_loop(e, k, p)))(
            trial_keys(1, 4)
        )
        rec, done, r, dur, t = (jax.tree.map(np.asarray, x) for x in (rec, done, r, dur, t))
        T, M = spec.T, spec.M
        dur = dur.reshape(dur.shape[:2] + (-1,)).sum(-1)  # sync: (J,) per joint step
        assert (rec.agent >= 0).all() and np.isfinite(rec.time).all(), name
        assert (np.diff(rec.time, axis=1) >= 0).all(), name  # completion order
        assert done[:, -1].all() and not done[:, :-1].any(), name
        t = t.reshape(t.shape[:2] + (-1,))[..., 0]  # sync: every agent's view has t
        assert (t[:, -1] == T).all() and (t[:, :-1] < T).all(), name
        k = int(params.k)
        final = M - np.round(rec.partial[:, -1] * M)
        np.testing.assert_allclose(
            r.sum(1), k - final - cost * dur.sum(1), rtol=1e-5, atol=1e-4, err_msg=name
        )


def test_step_auto_resets_and_spaces():
    spec = Spec(n1=6, n2=5, J=2, T=6, policy="rnd")
    params = make_params(k=1)
    env = make_env(spec, params)
    key = jax.random.PRNGKey(3)
    obs, es = env.reset(key, params)
    assert env.action_space(params).n == 4 * spec.M == obs.action_mask.shape[0]
    space = env.observation_space(params)
    assert space["mean"].shape == obs.mean.shape == (spec.M,)
    assert obs.t == 0 and obs.agent == 0 and np.all(np.asarray(obs.var) > 0)
    step = jax.jit(env.step)
    dones = []
    for i in range(spec.T + 1):
        a = env.policy_action(obs, params)
        obs, es, r, done, info = step(jax.random.PRNGKey(100 + i), es, a, params)
        dones.append(bool(done))
    assert dones == [False] * (spec.T - 1) + [True, False]
    # after the reset: a fresh trial from the step's key, one start decision taken
    o2, _ = env.reset(jax.random.PRNGKey(100 + spec.T - 1), params)
    assert int(obs.t) == 0 and int(obs.agent) == 1
    assert int(o2.agent) == 0
    img = env.image(obs)
    assert img.shape == (spec.n2, spec.n1, 8) and np.isfinite(np.asarray(img)).all()
    assert float(img[..., 2].sum()) == 1.0  # the agent's cell


def test_trial_does_not_depend_on_who_decides():
    """The trial's randomness is its own: the same actions give the same records whatever
    key the steps are given."""
    spec = Spec(n1=6, n2=5, J=2, T=6, policy="rnd")
    params = make_params(k=1)
    env = make_env(spec, params)

    def run(step_key):
        obs, es = env.reset(jax.random.PRNGKey(0), params)
        for i in range(spec.T):
            a = env.policy_action(obs, params)
            obs, es, *_ = env.step_env(jax.random.fold_in(step_key, i), es, a, params)
        return env.records(es)

    a, b = run(jax.random.PRNGKey(1)), run(jax.random.PRNGKey(2))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_gymnax_wrappers_run_on_as_gymnax():
    """gymnax's LogWrapper over `as_gymnax`, a masked draw from obs["action_mask"] (as a
    masked PPO reads it): episodes end when the trial does, the step has gymnax 1.1's six
    values, no action is invalid, and the logged return is the environment's."""
    pytest.importorskip("gymnax", reason="extra: nats_jax[rl]")
    from gymnax.wrappers import LogWrapper

    from nats_jax.env import as_gymnax

    spec = Spec(n1=5, n2=4, J=2, T=5, policy="rnd")
    params = make_params(k=1)
    env = make_env(spec, params, cost=0.1)
    genv = LogWrapper(as_gymnax(env))
    space = genv.observation_space(params)
    shape = space.spaces["observation"].shape
    assert shape == (spec.n2, spec.n1, 8) and genv.action_space(params).n == 4 * spec.M
    assert space.spaces["action_mask"].shape == (4 * spec.M,)
    obs, state = genv.reset(jax.random.PRNGKey(0), params)
    assert obs["observation"].shape == shape

    def body(c, k):
        obs, state, ret = c
        logits = jnp.where(obs["action_mask"], 0.0, -jnp.inf)
        a = jax.random.categorical(k, logits)
        out = genv.step(k, state, a, params)
        assert len(out) == 6
        obs, state, r, term, trunc, info = out
        return (obs, state, ret + r), (term, trunc, info["returned_episode_returns"], r, info)

    ks = jax.random.split(jax.random.PRNGKey(1), spec.T + 2)
    (_, state, _), (term, trunc, logged, r, info) = jax.jit(
        lambda ks: jax.lax.scan(body, (obs, state, 0.0), ks)
    )(ks)
    term, trunc, logged, r = (np.asarray(x) for x in (term, trunc, logged, r))
    assert term.tolist() == [False] * (spec.T - 1) + [True, False, False]
    assert not trunc.any() and not np.asarray(info["invalid"]).any()
    assert np.isfinite(np.asarray(info["time"])).all()
    np.testing.assert_allclose(logged[-1], r[: spec.T].sum(), rtol=1e-5)  # the episode's
    with pytest.raises(ConfigError, match="sim.mode='sync'.*as_jaxmarl"):  # the joint step's
        as_gymnax(make_env(Spec(n1=5, n2=4, J=2, T=5, policy="rnd", mode="sync"), params))


def test_random_action_is_uniform_over_the_valid_actions():
    """`random_action` (one draw, blocks of sqrt(A)) against the uniform law over a mask
    of 23 valid actions among 37 (A not a square): each frequency within 5 standard
    errors of 1/23 over 46,000 draws, invalid actions never; an empty mask gives -1
    (an invalid action, never a silent one)."""
    from nats_jax.env import random_action

    valid = np.random.default_rng(0).permutation(np.r_[np.ones(23), np.zeros(14)]).astype(bool)
    n = 46_000
    a = np.asarray(
        jax.jit(jax.vmap(lambda k: random_action(k, jnp.asarray(valid))))(
            jax.random.split(jax.random.PRNGKey(0), n)
        )
    )
    freq = np.bincount(a, minlength=37) / n
    assert (freq[~valid] == 0).all()
    p = 1 / 23
    assert np.abs(freq[valid] - p).max() < 5 * np.sqrt(p * (1 - p) / n)
    assert int(random_action(jax.random.PRNGKey(1), jnp.zeros(37, bool))) == -1


def test_auto_reset_only_where_done_is_the_plain_reset():
    """`step`'s reset, computed only when some environment of the batch is done (its
    batching rule), against the plain auto-reset (a reset for every environment at every
    step, picked where done): the same observations, rewards and dones, batched and
    alone; failures (rate 0.3) end the trials at different steps."""
    spec = Spec(n1=5, n2=4, J=2, T=5, policy="rnd")
    params = make_params(k=1, fail_rate=0.3)
    env = make_env(spec, params)

    def plain(key, es, a, params):
        obs, es, r, d, info = env.step_env(key, es, a, params)
        o2, e2 = env.reset(key, params)
        pick = lambda u, v: jax.tree.map(lambda x, y: jnp.where(d, x, y), u, v)  # noqa: E731
        return pick(o2, obs), pick(e2, es), r, d, info

    def run(step, key):
        obs, es = env.reset(key, params)

        def body(c, k):
            obs, es, r, d, _ = step(k, c[1], env.random_action(k, c[0]), params)
            return (obs, es), (r, d, obs.t, obs.agent, obs.mean)

        return jax.lax.scan(body, (obs, es), jax.random.split(key, 3 * spec.T))[1]

    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    got = jax.jit(jax.vmap(lambda k: run(env.step, k)))(keys)
    want = jax.jit(jax.vmap(lambda k: run(plain, k)))(keys)
    alone = jax.jit(lambda k: run(env.step, k))(keys[0])
    done = np.asarray(want[1])
    assert done.any() and not (done == done[:1]).all()  # trials end at different steps
    for x, y, z in zip(got, want, alone):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_array_equal(np.asarray(z), np.asarray(y)[0])
