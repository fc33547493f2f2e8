"""The open loop (model §14): the simulator as an environment a learner trains in and a
planner steps, with gymnax's signatures.

    env = nats_jax.make_env(spec, params)
    obs, state = env.reset(key, env.default_params)
    a = env.policy_action(obs, params)          # or a learner's action
    obs, state, reward, done, info = env.step(key, state, a, params)
    records = env.records(state)                # as nats_jax.make's, completion order

A trial pauses wherever an agent must decide: every agent at time 0, then (async) the
agent whose task completes, or (sync) each agent of a round in turn, the round running
after the last of them. `step` applies the deciding agent's action and runs the events
up to the next decision point, or to the end of the trial; `key` is only used to reset
when the trial is done (auto-reset), the trial's own randomness comes from its key
streams (model §9), so a trial is the same whoever decides. `step_env` is the same step
without the reset.

The phases are the closed loop's (`nats_jax.simulate.Simulator`: advance = complete,
deliver, record; choose, task, commit = decide, assign): the closed loop is this
environment plus `policy_action`, and a plain loop of `policy_action` and `step_env`
gives `nats_jax.make(spec, params).rollout`'s records bit for bit (tested).

Reward (a team reward): the decrease, over the events the step ran, of the number of
cells the pooled estimate gets wrong (model §8), minus `cost` times the chosen task's
duration (travel and sensing time). Before any measurement the estimate is empty, so
the mistakes start at k and an episode's return is k - (mistakes at the end) - cost x
(the summed durations). `done` when no decision remains: all T measurements have
completed (or every agent has failed).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import checks
from nats_jax.simulate import Record, Simulator, State, Turn, visible_source
from nats_jax.types import Params, Spec, View


class Observation(NamedTuple):
    """The deciding agent's view (model §14), from the data visible to it (model §6).

    `stats`, `clip`, `key` and `belief` are what its policy decides from
    (`SearchEnv.policy_action`); a learner reads the arrays above them (or the
    `image`)."""

    agent: jax.Array  # int32 () the deciding agent
    pos: jax.Array  # int32 () the cell it stands on
    count: jax.Array  # int32 () decisions it made before this one
    t: jax.Array  # int32 () measurements completed (all agents)
    mean: jax.Array  # (M,) SBL posterior mean of its visible data (model §3)
    var: jax.Array  # (M,) SBL posterior variance (the diagonal, for a dense posterior)
    valid: jax.Array  # bool (A,) the actions it may take
    stats: Any  # the sensor's raw statistics of its visible readings (View.stats)
    clip: Any  # (M,) clip evidence of its readings, for a belief that reads it; else None
    key: jax.Array  # (2,) its decision key (the trial's: policy_action uses it)
    belief: Any  # the policy's posterior of the pooled data where the agent sees all
    #              data (the one the closed loop hands the policy); else None


class EnvState(NamedTuple):
    """The paused trial: the loop's state, the pending turn and what the step has done."""

    loop: State  # the event loop's state (nats_jax.simulate.State)
    turn: Turn  # the decisions pending (the agents still to decide: `left`)
    pooled: Any  # the pooled data's (stats, belief, clip) at the turn (agents that see all)
    left: jax.Array  # bool (J,) agents of the turn that have not decided yet
    act: jax.Array  # int32 (J,) the turn's actions so far
    dist: jax.Array  # (J,) their metres
    dur: jax.Array  # (J,) their durations
    bad: jax.Array  # int32 (J,) their checks (checks.FIELDS' what)
    records: Record  # (T, ...) the records of the completed measurements (rows < loop.done)
    mistakes: jax.Array  # int32 () cells the pooled estimate gets wrong now
    over: jax.Array  # bool () no decision remains: the trial is done


class Discrete(NamedTuple):
    """Actions 0..n-1 (gymnax's `spaces.Discrete`)."""

    n: int

    def sample(self, key):
        return jax.random.randint(key, (), 0, self.n)

    def contains(self, x):
        return (x >= 0) & (x < self.n)


class Box(NamedTuple):
    """An array space (gymnax's `spaces.Box`)."""

    low: Any
    high: Any
    shape: tuple
    dtype: Any

    def sample(self, key):
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high).astype(
            self.dtype
        )

    def contains(self, x):
        return jnp.all((x >= self.low) & (x <= self.high))


class SearchEnv(NamedTuple):
    """A spec's environment (model §14): pure functions, nothing jitted."""

    spec: Spec
    sim: Simulator  # the event loop whose phases it runs
    default_params: Params
    cost: float  # reward's price of one unit of task time
    reset: Callable  # (key, params) -> (Observation, EnvState)
    step: Callable  # (key, EnvState, action, params) -> (obs, state, reward, done, info)
    step_env: Callable  # the same without the auto-reset
    records: Callable  # EnvState -> Record (T, ...), completion order
    policy_action: Callable  # (Observation, params) -> int32 (): spec.policy's decision
    action_space: Callable  # params -> Discrete(A)
    observation_space: Callable  # params -> {field: Box} of the Observation's arrays
    image: Callable  # Observation -> (n2, n1, C) float image (`image_channels`)
    num_actions: int
    random_action: Callable  # (key, Observation) -> int32 (): uniform over obs.valid


def make_env(spec: Spec, params: Params | None = None, *, cost: float = 0.0, policy=None):
    """The environment of `spec` (model §14), with gymnax's signatures (see the module).

    params: the default params (`nats_jax.config.make_params()` if None); they also fix
    where deciding agents' data come from, as for `nats_jax.make`. cost: the reward's
    price per unit of task time. policy: a Policy for `policy_action` instead of
    `spec.policy`'s (its sensor is the environment's)."""
    if spec.estimate is None:
        raise ValueError("make_env needs one estimate (spec.estimate 'policy' or 'llr')")
    if params is None:
        from nats_jax.config import make_params

        params = make_params()
    sim = Simulator(spec, policy=policy, visible=visible_source(spec, params))
    J, T, M = spec.J, spec.T, spec.M
    A = int(sim.sensor.table.any_valid.shape[0])
    agents = jnp.arange(J)
    check_valid = jnp.asarray(np.asarray(sim.sensor.table.any_valid, bool))
    write, remaining = _bookkeeping(spec)
    verdict = _verdict(spec, A, check_valid)
    records = _records(T)
    image = _image(sim, spec, A)
    observation_space = _observation_space(J, M, T, A)
    policy_action = _policy_action(sim)

    def commit_and_advance(es: EnvState, params: Params) -> EnvState:
        """Commits the turn's decisions, then runs the next event (round)."""
        s = sim.commit(es.loop, es.turn, es.act, es.dist, es.dur, es.bad)
        done0 = s.done
        s, rec, turn, pooled = sim.advance(s, params)
        es = write(es._replace(loop=s), done0, rec)
        return es._replace(turn=turn, pooled=pooled, left=turn.go)

    def run_turn(es: EnvState, params: Params) -> EnvState:
        """Where every agent of the turn has decided: commits the turn and runs events
        until an agent must decide or none remains (a while loop that runs no step
        otherwise, so under vmap no trial pays for another's branch)."""

        def cond(c):
            e, first = c
            return first | (~jnp.any(e.left) & remaining(e.loop))

        def body(c):
            return commit_and_advance(c[0], params), jnp.bool_(False)

        es, _ = jax.lax.while_loop(cond, body, (es, ~jnp.any(es.left)))
        return es._replace(over=~jnp.any(es.left))

    observe = _observer(sim, T)

    def reset_env(key, params: Params):
        es = _first_state(sim, spec, sim.init(key, params), params)
        es = run_turn(es, params)
        return observe(es, params), es

    def step_env(key, es: EnvState, action, params: Params):
        """The deciding agent takes `action`; events run to the next decision point."""
        del key  # the trial's randomness is its own (model §9)
        j = jnp.argmax(es.left)
        a = jnp.asarray(action, jnp.int32)
        dist, dur = sim.task(es.turn.key[j], es.loop, j, a, params)
        me = agents == j
        es = es._replace(
            left=es.left & ~me,
            act=jnp.where(me, a, es.act),
            dist=jnp.where(me, dist, es.dist),
            dur=jnp.where(me, dur, es.dur),
            bad=jnp.where(me, verdict(a), es.bad),
        )
        before = es.mistakes
        es = run_turn(es, params)
        reward = (before - es.mistakes).astype(dur.dtype) - cost * dur
        info = {"duration": dur, "measurements": es.loop.done, "time": es.turn.now}
        return observe(es, params), es, reward, es.over, info

    def step(key, es: EnvState, action, params: Params):
        """step_env, and a fresh trial from `key` where the trial is done (gymnax)."""
        obs, es, reward, done, info = step_env(key, es, action, params)
        obs_r, es_r = reset_env(key, params)
        pick = lambda r, x: jax.tree.map(lambda u, v: jnp.where(done, u, v), r, x)  # noqa: E731
        return pick(obs_r, obs), pick(es_r, es), reward, done, info

    def action_space(params: Params | None = None):
        return Discrete(A)

    return SearchEnv(
        spec=spec,
        sim=sim,
        default_params=params,
        cost=float(cost),
        reset=reset_env,
        step=step,
        step_env=step_env,
        records=records,
        policy_action=policy_action,
        action_space=action_space,
        observation_space=observation_space,
        image=image,
        num_actions=A,
        random_action=_sampler(sim),
    )


def _observer(sim: Simulator, T: int):
    # The observation's posterior is the pooled belief the loop has computed where the
    # agent sees the pooled data and the policy's belief is the sensor's posterior.
    belief_fn = getattr(sim.policy.belief, "__wrapped__", sim.policy.belief)
    reuse = sim.visible == "pooled" and belief_fn is sim.model.posterior

    def observe(es: EnvState, params: Params) -> Observation:
        s, j = es.loop, jnp.argmax(es.left).astype(jnp.int32)
        pooled = es.pooled
        view, belief = sim.view(s, j, es.turn.now, pooled, T)
        post = belief if reuse else sim.model.posterior(*view.stats, params)
        var = post[1] if post[1].ndim == 1 else jnp.diagonal(post[1])
        return Observation(
            agent=j,
            pos=view.pos,
            count=view.count,
            t=s.done,
            mean=sim.model.mean(post),
            var=var,
            valid=sim.valid_actions(s, j, params),
            stats=view.stats,
            clip=view.clip,
            key=es.turn.key[j],
            belief=belief,
        )

    return observe


def _sampler(sim: Simulator):
    def sample(key, obs: Observation):
        """A uniform draw among the observation's valid actions: the sensor's
        (`Sensor.uniform_action`: one listed draw where every agent has the table's
        actions), else `random_action`."""
        return sim.sensor.uniform_action(key, obs.valid, random_action)

    return sample


def random_action(key, valid):
    """A uniform draw among the valid actions `valid` (bool (A,)) from one random
    integer: the u-th valid action, u uniform below their number (action 0 where none is
    valid). The u-th is found in blocks of about sqrt(A) actions (the block, then the
    action in it), so a draw costs O(A) where a draw per action (a masked
    `jax.random.categorical`) costs more than an event of the trial on CPU."""
    A = valid.shape[0]
    B = max(int(np.ceil(np.sqrt(A))), 1)
    v = jnp.zeros(B * B, jnp.int32).at[:A].set(valid.astype(jnp.int32)).reshape(B, B)
    per = jnp.sum(v, axis=1)
    upto = jnp.cumsum(per)  # valid actions up to the end of each block
    u = jax.random.randint(key, (), 0, jnp.maximum(upto[-1], 1))
    blk = jnp.argmax(upto > u)
    inner = u - (upto[blk] - per[blk])  # its rank inside the block
    a = blk * B + jnp.argmax(jnp.cumsum(v[blk]) > inner)
    return jnp.where(upto[-1] > 0, a, 0).astype(jnp.int32)


def _bookkeeping(spec: Spec):
    """The environment's record keeping: mistakes of a record, writing an advance's
    records, whether a trial has tasks left."""
    T, M = spec.T, spec.M

    def mistakes_of(rec: Record):
        """Cells wrong, from a record's fraction right (exact: an integer over M)."""
        return (M - jnp.round(rec.partial * M)).astype(jnp.int32)

    def write(es: EnvState, done0, rec: Record) -> EnvState:
        """Writes an advance's valid records at rows done0.. and updates the mistakes."""
        rec = rec if spec.mode == "sync" else jax.tree.map(lambda x: x[None], rec)
        valid = rec.agent >= 0
        rows = jnp.where(valid, done0 + jnp.cumsum(valid) - 1, T)  # T: dropped
        # masked elementwise writes (a scatter at per-trial rows under vmap is slower)
        at = jnp.arange(T)

        def put(b, r):
            for n in range(rows.shape[0]):
                hit = (at == rows[n]).reshape((T,) + (1,) * (b.ndim - 1))
                b = jnp.where(hit, r[n], b)
            return b

        records = jax.tree.map(put, es.records, rec)
        last = jnp.argmax(jnp.where(valid, jnp.arange(valid.shape[0]), -1))
        now = mistakes_of(jax.tree.map(lambda x: x[last], rec))
        mistakes = jnp.where(jnp.any(valid), now, es.mistakes)
        return es._replace(records=records, mistakes=mistakes)

    def remaining(s: State):
        """Tasks that will still complete or start (the trial is not over)."""
        return jnp.any(jnp.isfinite(s.finish) & ((s.finish <= s.fail) | (s.action < 0)))

    return write, remaining


def _first_state(sim: Simulator, spec: Spec, s: State, params: Params) -> EnvState:
    """The EnvState of a trial's initial State before its first events run."""
    J, T = spec.J, spec.T
    ftype = jnp.result_type(float)
    _, rec0, turn0, pooled0 = jax.eval_shape(lambda: sim.advance(s, params))
    zeros = lambda x: jnp.zeros(x.shape, x.dtype)  # noqa: E731
    lead = 0 if spec.mode == "async" else 1  # a sync round's records are (J, ...)
    none = Turn(
        agent=jnp.int32(0),
        now=jnp.zeros((), ftype),
        key=jnp.zeros(turn0.key.shape, turn0.key.dtype),
        go=jnp.zeros(J, bool),
        at=jnp.zeros(J, bool),
        keep=jnp.ones(J, bool),
    )
    es = EnvState(
        loop=s,
        turn=none,
        pooled=jax.tree.map(zeros, pooled0),
        left=jnp.zeros(J, bool),
        act=jnp.zeros(J, jnp.int32),
        dist=jnp.zeros(J, ftype),
        dur=jnp.zeros(J, ftype),
        bad=jnp.zeros(J, jnp.int32),
        records=jax.tree.map(lambda x: jnp.zeros((T,) + x.shape[lead:], x.dtype), rec0),
        mistakes=jnp.sum(s.beta > 0, dtype=jnp.int32),  # the empty estimate's
        over=jnp.bool_(False),
    )
    return es


def _policy_action(sim: Simulator):
    def policy_action(obs: Observation, params: Params):
        """The decision the spec's policy takes from `obs` (with its trial's key)."""
        view = View(stats=obs.stats, pos=obs.pos, agent=obs.agent, count=obs.count, clip=obs.clip)
        a, _ = sim.choose(obs.key, view, obs.belief, params)
        return a

    return policy_action


def _verdict(spec: Spec, A: int, check_valid):
    def verdict(a):
        if not spec.check_actions:
            return jnp.int32(checks.OK)
        inside = (a >= 0) & (a < A)
        ok = check_valid[jnp.clip(a, 0, A - 1)]
        return jnp.where(inside, jnp.where(ok, checks.OK, checks.INVALID), checks.RANGE)

    return verdict


def _records(T: int):
    def records(es: EnvState) -> Record:
        """Records of the completed measurements, completion order (T, ...); rows past
        the last completion (every agent failed) repeat the last metrics with agent -1,
        action -1, time inf and exposure 0, as the closed loop's empty events."""
        r = es.records
        n = es.loop.done
        filled = jnp.arange(T) < n
        last = jax.tree.map(lambda x: x[jnp.maximum(n - 1, 0)], r)

        def fill(x, l, v):
            v = jnp.broadcast_to(v, x.shape) if np.ndim(v) == 0 else v
            m = filled.reshape((T,) + (1,) * (x.ndim - 1))
            return jnp.where(m, x, v)

        return Record(
            full=fill(r.full, None, last.full),
            partial=fill(r.partial, None, last.partial),
            found=fill(r.found, None, last.found),
            agent=fill(r.agent, None, -1),
            action=fill(r.action, None, -1),
            time=fill(r.time, None, jnp.inf),
            travel=fill(r.travel, None, es.loop.travel),
            exposure=fill(r.exposure, None, 0.0),
            **{  # model §16's packed supports (world.motion=walk)
                f: fill(getattr(r, f), None, getattr(last, f))
                for f in ("truth", "est")
                if getattr(r, f) is not None
            },
        )

    return records


def _image(sim: Simulator, spec: Spec, A: int):
    M, T = spec.M, spec.T
    # The image's per-cell action channels: the valid actions standing at each cell;
    # where the table has c actions per cell in cell order (the pyramid's 4 directions),
    # one channel per direction, else the share of the cell's actions that are valid.
    at = np.asarray(sim.sensor.table.pos)
    per = A // M if A % M == 0 and np.array_equal(at, np.arange(A) // max(A // M, 1)) else 0
    n_at = np.maximum(np.bincount(at, minlength=M), 1).astype(np.float32)
    at_j = jnp.asarray(at)

    def image(obs: Observation):
        """(n2, n1, C) image of an observation for convolutional networks, C =
        `image_channels`: the posterior mean, log10 of the posterior variance, the
        agent's cell (one-hot), t / T everywhere, then the valid actions per cell (one
        channel per direction where the table has one action per direction and cell,
        else the share of the cell's actions that are valid). Row h, column l is cell
        h n1 + l (model §2)."""
        f = obs.mean.dtype
        here = (jnp.arange(M) == obs.pos).astype(f)
        t = jnp.full(M, obs.t / T, f)
        chans = [obs.mean, jnp.log10(jnp.maximum(obs.var, 1e-30)), here, t]
        if per:
            chans += list(obs.valid.reshape(M, per).astype(f).T)
        else:
            share = jnp.zeros(M, f).at[at_j].add(obs.valid.astype(f)) / n_at.astype(f)
            chans.append(share)
        return jnp.stack(chans, axis=-1).reshape(spec.n2, spec.n1, len(chans))

    return image


def _observation_space(J: int, M: int, T: int, A: int):
    def observation_space(params: Params | None = None):
        f = jnp.result_type(float)
        return {
            "agent": Box(0, J - 1, (), jnp.int32),
            "pos": Box(0, M - 1, (), jnp.int32),
            "count": Box(0, T, (), jnp.int32),
            "t": Box(0, T, (), jnp.int32),
            "mean": Box(-jnp.inf, jnp.inf, (M,), f),
            "var": Box(0.0, jnp.inf, (M,), f),
            "valid": Box(0, 1, (A,), jnp.bool_),
        }

    return observation_space


def as_gymnax(env: SearchEnv):
    """`env` as a `gymnax.environments.environment.Environment` (the `rl` extra), so
    gymnax's wrappers (LogWrapper, FlattenObservationWrapper, ...) and PureJaxRL-style
    learners run on it: observations are `env.image` arrays (n2, n1, C) in a Box, the
    actions a Discrete(A), the state the EnvState, the params nats_jax's Params; an
    episode ends when the trial does (no time-limit truncation)."""
    from gymnax.environments import environment, spaces

    class GymnaxSearch(environment.Environment):
        def __init__(self):
            super().__init__()
            self.search = env

        @property
        def default_params(self):
            return env.default_params

        @property
        def name(self) -> str:
            return f"nats_jax-{env.spec.policy}-{env.spec.n1}x{env.spec.n2}"

        @property
        def num_actions(self) -> int:
            return env.num_actions

        def reset_env(self, key, params):
            obs, state = env.reset(key, params)
            return env.image(obs), state

        def step_env(self, key, state, action, params):
            obs, state, reward, done, info = env.step_env(key, state, action, params)
            return env.image(obs), state, reward, done, info

        def is_truncated(self, state, params):
            return jnp.bool_(False)

        def is_terminated(self, state, params):
            return state.over

        def action_space(self, params=None):
            return spaces.Discrete(env.num_actions)

        def observation_space(self, params=None):
            obs, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), env.default_params)
            shape = jax.eval_shape(env.image, obs).shape
            return spaces.Box(-jnp.inf, jnp.inf, shape, jnp.result_type(float))

    return GymnaxSearch()
