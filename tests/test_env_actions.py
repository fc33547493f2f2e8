"""The environment's surface (model §14): invalid actions are never silent (refused at
trace time, or reported in info["invalid"], the episode ended and the trial flagged);
params checked as `make` checks them; the observation's action_mask is the deciding
agent's `Sensor.valid_actions` (a team's aerial agent included); the reward's estimate is
the environment's, not the policy's; the adapters (gymnax in test_env.py, JaxMARL here)."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hydra import compose, initialize_config_module

from nats_jax import checks, config
from nats_jax.checks import ActionError
from nats_jax.config import make_params
from nats_jax.env import Box, Observation, make_env
from nats_jax.schema import ConfigError
from nats_jax.types import Spec, View

SPEC = Spec(n1=6, n2=6, J=2, T=6, policy="rnd")  # 36 cells, A = 144


def _team(aerial_range=1):
    ov = ["team=ground_aerial", "grid.n1=6", "grid.n2=6", "T=6", "k=2"]
    with initialize_config_module("nats_jax.conf", version_base=None):
        run = config.build(compose("config", overrides=ov + [f"team.aerial_range={aerial_range}"]))
    return run.spec, run.params


@pytest.fixture(scope="module")
def pyramid():
    params = make_params(k=2)
    env = make_env(SPEC, params)
    obs, es = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    return env, params, obs, es


@pytest.mark.parametrize("action", [3.7, 144 - 0.5, True, np.bool_(False), jnp.float32(2.0)])
def test_a_non_integer_action_is_refused_at_trace_time(pyramid, action):
    env, params, _, es = pyramid
    with pytest.raises(TypeError, match=r"^action: dtype \w+; allowed: an integer") as e:
        jax.eval_shape(env.step_env, jax.random.PRNGKey(1), es, action, params)
    assert "\n" not in str(e.value)
    with pytest.raises(TypeError, match="action: shape"):
        jax.eval_shape(env.step_env, jax.random.PRNGKey(1), es, jnp.zeros(2, jnp.int32), params)


def test_out_of_range_and_invalid_actions_are_reported_and_end_the_episode(pyramid):
    """A + 5, -1 and an action the table marks invalid (a corner facing off the grid)
    against a valid one, from the same state: info["invalid"], done, reward 0, no
    measurement and no task; the trial's check names the case, and `records` (concrete
    state) and `refuse` raise ActionError; the valid one runs on."""
    env, params, obs, es = pyramid
    A = env.num_actions
    table_bad = int(np.flatnonzero(~np.asarray(env.sim.sensor.table.any_valid))[0])
    good = int(np.flatnonzero(np.asarray(obs.action_mask))[0])
    actions = jnp.asarray([A + 5, -1, table_bad, good], jnp.int32)
    step = jax.jit(jax.vmap(lambda a: env.step_env(jax.random.PRNGKey(1), es, a, params)))
    obs2, es2, r, done, info = step(actions)
    assert np.asarray(info["invalid"]).tolist() == [True, True, True, False]
    assert np.asarray(done).tolist() == [True, True, True, False]
    assert (
        np.asarray(r)[:3].tolist() == [0.0] * 3
        and np.asarray(info["duration"])[:3].tolist() == [0.0] * 3
    )
    assert np.isfinite(np.asarray(info["time"])).all()
    check = np.asarray(es2.loop.check)
    assert check[:, 0].tolist() == [checks.RANGE, checks.RANGE, checks.INVALID, checks.OK]
    assert check[:3, 3].tolist() == [A + 5, -1, table_bad]
    # no task was taken: the agent still has no action, nothing is measured
    assert (np.asarray(es2.loop.action)[:3] == np.asarray(es.loop.action)).all()
    for i in range(3):
        one = jax.tree.map(lambda x, i=i: x[i], es2)
        with pytest.raises(ActionError, match=f"step was given action {int(actions[i])} "):
            env.records(one)
        # a step of the ended trial does nothing
        _, es3, r3, d3, info3 = env.step_env(jax.random.PRNGKey(2), one, good, params)
        assert bool(d3) and float(r3) == 0.0 and not bool(info3["invalid"])
        assert int(es3.loop.done) == int(one.loop.done)
    with pytest.raises(ActionError, match="3 of 4 trials"):
        env.refuse(es2)
    ok = jax.tree.map(lambda x: x[3], es2)
    env.records(ok)  # not flagged: no error
    assert int(ok.loop.done) == 0 and not bool(ok.over)


def test_random_action_honours_the_mask_and_returns_minus_one_for_none(pyramid):
    """A narrowed mask of 3 actions: every draw among them, each drawn; an empty mask
    gives -1, which the step reports as invalid."""
    env, params, obs, es = pyramid
    allowed = np.flatnonzero(np.asarray(obs.action_mask))[[0, 5, 9]]
    narrow = jnp.zeros(env.num_actions, bool).at[allowed].set(True)
    draws = jax.jit(jax.vmap(lambda k: env.random_action(k, obs._replace(action_mask=narrow))))(
        jax.random.split(jax.random.PRNGKey(4), 300)
    )
    assert set(np.asarray(draws).tolist()) == set(allowed.tolist())
    none = obs._replace(action_mask=jnp.zeros(env.num_actions, bool))
    a = env.random_action(jax.random.PRNGKey(5), none)
    assert int(a) == -1
    _, _, _, done, info = jax.jit(env.step_env)(jax.random.PRNGKey(1), es, a, params)
    assert bool(info["invalid"]) and bool(done)


def test_params_are_checked_as_make_checks_them(pyramid):
    """k = 99 on 36 cells: concrete params raise at reset, at step and at make_env;
    traced ones flag the trial (records refuse it). cost -1, nan, inf: refused."""
    env, params, _, es = pyramid
    bad = params._replace(k=jnp.int32(99))
    key = jax.random.PRNGKey(0)
    with pytest.raises(
        ConfigError, match=r"^invalid config: k=99; allowed: an integer in \[0, M=36\]$"
    ):
        env.reset(key, bad)
    with pytest.raises(ConfigError, match="k=99"):
        env.step_env(key, es, 0, bad)
    with pytest.raises(ConfigError, match="k=99"):
        make_env(SPEC, bad)
    _, es_bad = jax.jit(env.reset)(key, bad)
    assert int(es_bad.loop.check[0]) == checks.PARAMS
    with pytest.raises(ActionError, match=r"params outside their rules: k=99"):
        env.records(es_bad)
    for cost in (-1.0, float("nan"), float("inf"), "1"):
        with pytest.raises(
            ConfigError, match=r"^invalid config: cost=.*; allowed: a finite number >= 0"
        ):
            make_env(SPEC, params, cost=cost)
    with pytest.raises(ConfigError, match="estimate"):
        make_env(SPEC, params, estimate="bints")


def test_the_aerial_agents_mask_and_verdict_are_its_own():
    """ground/aerial team, aerial range 1: the aerial agent (slot 2) standing at the
    start cell may fly only to cells within one step; an action valid in the table
    (every cell) but farther is not in its observation's mask, is reported invalid by the
    environment, and the closed loop's verdict (`checks.decide`) flags it too."""
    spec, params = _team(1)
    env = make_env(spec, params)
    obs, es = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    step = jax.jit(env.step_env)
    n1 = spec.n1
    for _ in range(2):  # the ground agents' start decisions (cells are reachable)
        assert int(obs.agent) < 2 and np.asarray(obs.action_mask).all()
        obs, es, _, _, info = step(jax.random.PRNGKey(1), es, obs.pos, params)
        assert not bool(info["invalid"])
    assert int(obs.agent) == 2
    pos = int(obs.pos)
    h, w = divmod(pos, n1)
    cells = np.arange(spec.M)
    near = (np.abs(cells // n1 - h) <= 1) & (np.abs(cells % n1 - w) <= 1)
    np.testing.assert_array_equal(np.asarray(obs.action_mask), near)  # independent: by hand
    far = int(np.flatnonzero(~near)[0])
    assert np.asarray(env.sim.sensor.table.any_valid)[far]  # the table's mask allows it
    _, es2, _, done, info = step(jax.random.PRNGKey(1), es, far, params)
    assert bool(info["invalid"]) and bool(done)
    assert int(es2.loop.check[0]) == checks.INVALID and int(es2.loop.check[2]) == 2
    # the closed loop: one verdict, the agent's own mask
    pol = env.sim.policy._replace(decide=lambda key, view, params, post: jnp.int32(far))
    view = View(stats=obs.stats, pos=obs.pos, agent=obs.agent, count=obs.count, clip=obs.clip)
    _, what = checks.decide(pol, spec, jax.random.PRNGKey(2), view, params, None)
    assert int(what) == checks.INVALID
    near_one = int(np.flatnonzero(near)[0])
    pol = pol._replace(decide=lambda key, view, params, post: jnp.int32(near_one))
    assert int(checks.decide(pol, spec, jax.random.PRNGKey(2), view, params, None)[1]) == checks.OK


@pytest.mark.parametrize("sensing", ["pyramid", "region"])
def test_action_mask_is_the_sensors_for_every_sensor(sensing):
    """The observation carries the deciding agent's mask: the table's for one-hot
    pyramid and region sensing (per-agent masks: the team test above); all 11 fields are
    in the observation space."""
    extra = dict(sensing="region", one_sided=False) if sensing == "region" else {}
    spec = Spec(n1=6, n2=6, J=2, T=6, policy="rnd", **extra)
    params = make_params(k=2, gamma0=100.0, sigma2=0.01) if extra else make_params(k=2)
    env = make_env(spec, params)
    obs, _ = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    np.testing.assert_array_equal(
        np.asarray(obs.action_mask), np.asarray(env.sim.sensor.table.any_valid)
    )
    space = env.observation_space(params)
    assert set(space) == set(Observation._fields)
    assert space["action_mask"].shape == obs.action_mask.shape
    boxes = jax.tree.leaves(space["stats"], is_leaf=lambda b: isinstance(b, Box))
    assert [b.shape for b in boxes] == [x.shape for x in jax.tree.leaves(obs.stats)]


def _rewards(env, params, key, T):
    """Rewards and final records of T random valid actions drawn from the trial key."""

    def run(key):
        obs, es = env.reset(key, params)

        def body(c, k):
            obs, es = c
            obs, es, r, done, info = env.step_env(k, es, env.random_action(k, obs), params)
            return (obs, es), (r, info["time"])

        (_, es), (r, t) = jax.lax.scan(body, (obs, es), jax.random.split(key, T))
        return r, t, env.records(es)

    return jax.jit(run)(key)


def test_the_reward_estimate_is_the_environments_not_the_policys():
    """The same actions (the trial's randomness is its own) under bints and nats give the
    same rewards with the default SBL estimate, whose return is k minus the final
    mistakes of the SBL records (nats scores SBL's support); estimate="metrics" scores
    bints' own estimate (its records), which differs on this trial (what the reward
    scored before for every policy)."""
    params = make_params(k=2)
    key = jax.random.split(jax.random.PRNGKey(3), 8)[1]  # a trial where they differ
    spec = Spec(n1=6, n2=6, J=2, T=8, policy="nats")
    r_nats, t, rec = _rewards(make_env(spec, params), params, key, spec.T)
    bints = Spec(**{**spec.__dict__, "policy": "bints"})
    r_b, _, _ = _rewards(make_env(bints, params), params, key, spec.T)
    np.testing.assert_array_equal(np.asarray(r_b), np.asarray(r_nats))
    M = spec.M
    final = M - np.round(np.asarray(rec.partial)[-1] * M)
    np.testing.assert_allclose(np.asarray(r_nats).sum(), 2 - final, atol=1e-4)
    assert np.isfinite(np.asarray(t)).all()  # info["time"] at the end too
    r_m, _, rec_b = _rewards(make_env(bints, params, estimate="metrics"), params, key, spec.T)
    assert (np.asarray(r_m) != np.asarray(r_nats)).any()  # bints' own estimate differs
    final_b = M - np.round(np.asarray(rec_b.partial)[-1] * M)
    np.testing.assert_allclose(np.asarray(r_m).sum(), 2 - final_b, atol=1e-4)


def test_import_nats_jax_exposes_env():
    code = (
        "import nats_jax; print(nats_jax.env.make_env.__name__, nats_jax.env.as_jaxmarl.__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["make_env", "as_jaxmarl"]


def test_as_jaxmarl_runs_an_ippo_style_loop():
    """JaxMARL's LogWrapper over `as_jaxmarl` (sync, J = 2, T = 6: three rounds), random
    actions drawn from `get_avail_actions`: dones["__all__"] at the third step, rewards the
    team reward for each agent, and the episode the same as the environment's joint step
    with the same (J,) actions. Async is refused."""
    pytest.importorskip("jaxmarl", reason="extra: nats_jax[rl]")
    from jaxmarl.wrappers.baselines import LogWrapper

    from nats_jax.env import as_jaxmarl, random_action

    spec = Spec(n1=6, n2=6, J=2, T=6, policy="rnd", mode="sync")
    params = make_params(k=2, p_drop=0.3)
    env = make_env(spec, params, cost=0.05)
    menv = LogWrapper(as_jaxmarl(env))
    names = ["agent_0", "agent_1"]
    assert menv.agents == names and menv.action_space("agent_0").n == env.num_actions

    def run(key):
        obs, state = menv.reset(key)
        assert obs["agent_0"].shape == (6, 6, 8)

        def body(state, k):
            avail = menv.get_avail_actions(state.env_state)
            acts = {
                a: random_action(jax.random.fold_in(k, i), avail[a]) for i, a in enumerate(names)
            }
            obs, state, r, dones, info = menv.step(k, state, acts)
            return state, (acts, r, dones, info["returned_episode_returns"], info["invalid"])

        return jax.lax.scan(body, state, jax.random.split(jax.random.fold_in(key, 1), 4))

    _, (acts, r, dones, logged, invalid) = jax.jit(run)(jax.random.PRNGKey(0))
    assert np.asarray(dones["__all__"]).tolist() == [False, False, True, False]
    np.testing.assert_array_equal(np.asarray(r["agent_0"]), np.asarray(r["agent_1"]))
    assert not np.asarray(invalid).any()
    ret = np.asarray(r["agent_0"])[:3].sum()
    np.testing.assert_allclose(np.asarray(logged)[2], [ret, ret], rtol=1e-6)

    def joint(key):  # the environment's own joint sync step, the same actions
        obs, es = env.reset(key, params)
        rs = []
        for n in range(3):
            a = jnp.stack([acts[name][n] for name in names])
            obs, es, rr, done, _ = env.step_env(key, es, a, params)
            rs.append(rr)
        return jnp.stack(rs), done

    rs, done = jax.jit(joint)(jax.random.PRNGKey(0))
    assert bool(done)
    np.testing.assert_array_equal(np.asarray(rs), np.asarray(r["agent_0"])[:3])
    with pytest.raises(ConfigError, match="sim.mode='async'"):
        as_jaxmarl(make_env(Spec(n1=6, n2=6, J=2, T=6, policy="rnd"), params))
