"""The open loop (model §14): the simulator as an environment a learner trains in and a
planner steps.

    env = nats_jax.make_env(spec, params)
    obs, state = env.reset(key, env.default_params)
    a = env.policy_action(obs, params)          # or a learner's action (obs.action_mask)
    obs, state, reward, done, info = env.step(key, state, a, params)
    records = env.records(state)                # as nats_jax.make's, completion order

`reset(key, params) -> (obs, state)` and `step(key, state, action, params) -> (obs,
state, reward, done, info)`: five values, gymnax's `step_env` signature (and gymnax's
`step` before 1.0); `as_gymnax(env)` is the installed gymnax's `Environment`, whose
`step` returns six (gymnax 1.1: obs, state, reward, terminated, truncated, info), and
`as_jaxmarl(env)` a JaxMARL `MultiAgentEnv` (sync mode: every deciding agent at once).

A trial pauses wherever an agent must decide: every agent at time 0, then (async) the
agent whose task completes, or (sync) each agent of a round in turn, the round running
after the last of them. `step` applies the deciding agent's action and runs the events
up to the next decision point, or to the end of the trial; `key` is only used to reset
when the trial is done (auto-reset), the trial's own randomness comes from its key
streams (model §9), so a trial is the same whoever decides. `step_env` is the same step
without the reset; a step of a done trial does nothing (reward 0).

Actions. The observation's `action_mask` (bool (A,)) is the deciding agent's valid
actions where it stands (`Sensor.valid_actions`, the mask the closed loop's check reads
too: `checks.verdict`). An action whose dtype is not an integer (a float, a bool) is
refused when `step` is traced (TypeError, one line). An action out of range (< 0 or
>= A) or not in the mask is invalid: `info["invalid"]` is true, the trial's check is
flagged (`records` and `refuse` raise ActionError for it, as the runner does for a
policy's bad action) and the episode ends at once, no task taken (reward 0; jumanji's
rule for an invalid action): no invalid action is ever measured.

Reward (a team reward): the decrease, over the events the step ran, of the number of
cells the environment's estimate gets wrong (`estimate`: SBL's support estimate of the
sensor's posterior of the pooled data by default, whatever the spec's policy; model §8),
minus `cost` times the chosen task's duration (travel and sensing time). Before any
measurement the estimate is empty, so the mistakes start at k and an episode's return
is k - (mistakes at the end) - cost x (the summed durations). `done` when no decision
remains: all T measurements have completed (or every agent has failed).

The phases are the closed loop's (`nats_jax.simulate.Simulator`: advance = complete,
deliver, record; choose, task, commit = decide, assign): the closed loop is this
environment plus `policy_action`, and a plain loop of `policy_action` and `step_env`
gives `nats_jax.make(spec, params).rollout`'s records bit for bit (tested).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import checks, sbl
from nats_jax.schema import ConfigError
from nats_jax.simulate import Record, Simulator, State, Turn, visible_source
from nats_jax.types import Params, Spec, View


class Observation(NamedTuple):
    """The deciding agent's view (model §14), from the data visible to it (model §6).

    `stats`, `clip`, `key` and `belief` are what its policy decides from
    (`SearchEnv.policy_action`); a learner reads the arrays above them (or the
    `image`). `observation(spec, sensor)` builds it from a `View`, as a deployed policy
    sees it."""

    agent: jax.Array  # int32 () the deciding agent
    pos: jax.Array  # int32 () the cell it stands on
    count: jax.Array  # int32 () decisions it made before this one
    t: jax.Array  # int32 () measurements completed (all agents)
    mean: jax.Array  # (M,) SBL posterior mean of its visible data (model §3)
    var: jax.Array  # (M,) SBL posterior variance (the diagonal, for a dense posterior)
    action_mask: jax.Array  # bool (A,) the actions it may take where it stands
    #                         (`Sensor.valid_actions`; an action outside it is invalid)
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
    mistakes: jax.Array  # int32 () cells the environment's estimate gets wrong now
    over: jax.Array  # bool () no decision remains (or an invalid action ended it): done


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
    estimate: str  # what the reward scores: "sbl" or "metrics" (see `make_env`)
    reset: Callable  # (key, params) -> (Observation, EnvState)
    step: Callable  # (key, EnvState, action, params) -> (obs, state, reward, done, info)
    step_env: Callable  # the same without the auto-reset
    records: Callable  # EnvState -> Record (T, ...), completion order (refuses a flagged
    #                    trial where the state is concrete: `refuse`)
    refuse: Callable  # EnvState (any batch shape) -> None; ActionError, one line, for a
    #                   trial flagged by an invalid action or bad params
    policy_action: Callable  # (Observation, params) -> int32 (): spec.policy's decision
    action_space: Callable  # params -> Discrete(A)
    observation_space: Callable  # params -> {field: Box (or a pytree of them)}, all 11
    image: Callable  # Observation -> (n2, n1, C) float image (`make_image`)
    observe: Callable  # (EnvState, params, agent=None) -> Observation of `agent` (None:
    #                    the deciding one) at the pending turn
    num_actions: int
    random_action: Callable  # (key, Observation) -> int32 (): uniform over
    #                          obs.action_mask, -1 where it is empty (see `random_action`)


ESTIMATES = ("sbl", "metrics")


def make_env(
    spec: Spec, params: Params | None = None, *, cost: float = 0.0, estimate: str = "sbl",
    policy=None,
):  # fmt: skip
    """The environment of `spec` (model §14; see the module for the signatures).

    params: the default params (`nats_jax.config.make_params()` if None); they also fix
    where deciding agents' data come from, as for `nats_jax.make`, and must keep k in
    [0, M] (ConfigError; `reset` and `step` check the params they are given the same
    way: at once where concrete, else the trial is flagged and `records` refuses it).
    cost: the reward's price per unit of task time, finite and >= 0. estimate: the
    support the reward scores, "sbl" (SBL's support estimate of the sensor's posterior
    of the pooled data, model §8: the same for every policy) or "metrics" (the one the
    records score: spec.estimate's, the policy's own or llr). policy: a Policy for
    `policy_action` instead of `spec.policy`'s (its sensor is the environment's)."""
    params = _check_args(spec, params, cost, estimate)
    sim = Simulator(spec, policy=policy, visible=visible_source(spec, params))
    J, T, M = spec.J, spec.T, spec.M
    A = int(sim.sensor.table.any_valid.shape[0])
    agents = jnp.arange(J)
    write, remaining = _bookkeeping(spec)
    wrong = _mistakes(sim, estimate)
    records_of = _records(T)
    image = make_image(spec, sim.sensor)
    policy_action = _policy_action(sim)
    observe = _observer(sim, T)

    def commit_and_advance(es: EnvState, params: Params) -> EnvState:
        """Commits the turn's decisions, then runs the next event (round)."""
        s = sim.commit(es.loop, es.turn, es.act, es.dist, es.dur, es.bad)
        done0 = s.done
        s, rec, turn, pooled = sim.advance(s, params)
        es = write(es._replace(loop=s), done0, rec)
        live = jnp.any(rec.agent >= 0)  # an empty event (every agent failed) scores nothing
        es = es._replace(mistakes=jnp.where(live, wrong(s, rec, pooled, params), es.mistakes))
        return es._replace(turn=turn, pooled=pooled, left=turn.go)

    def run_turn(es: EnvState, params: Params) -> EnvState:
        """Where every agent of the turn has decided: commits the turn and runs events
        until an agent must decide or none remains (a while loop that runs no step
        otherwise, so under vmap no trial pays for another's branch). A trial already
        over (an invalid action) runs nothing."""

        def cond(c):
            e, first = c
            return ~e.over & (first | (~jnp.any(e.left) & remaining(e.loop)))

        def body(c):
            return commit_and_advance(c[0], params), jnp.bool_(False)

        es, _ = jax.lax.while_loop(cond, body, (es, ~jnp.any(es.left)))
        return es._replace(over=es.over | ~jnp.any(es.left))

    def reset_env(key, params: Params):
        es = _first_state(sim, spec, sim.init(key, params), params)
        es = run_turn(es, params)
        return observe(es, params), es

    def step_env(key, es: EnvState, action, params: Params):
        """The deciding agent takes `action`; events run to the next decision point. An
        invalid action (out of range, or outside the agent's action_mask) ends the
        episode with no task taken (see the module)."""
        del key  # the trial's randomness is its own (model §9)
        a = _action(action)
        s = es.loop
        check = checks.params_check(spec, params)  # params given to this step
        j = jnp.argmax(es.left)
        what = checks.verdict(sim.valid_actions(s, j, params), a)
        invalid = (what != checks.OK) & ~es.over
        dist, dur = sim.task(es.turn.key[j], s, j, a, params)
        off = invalid | es.over  # no task is taken
        dist, dur = jnp.where(off, 0.0, dist), jnp.where(off, 0.0, dur)
        me = (agents == j) & ~off
        check = jnp.where(s.check[0] == checks.OK, check, s.check)  # the first flag kept
        s = s._replace(check=checks.merge(check, what, invalid, s.done, j, a))
        es = es._replace(
            loop=s,
            left=es.left & ~me,
            act=jnp.where(me, a, es.act),
            dist=jnp.where(me, dist, es.dist),
            dur=jnp.where(me, dur, es.dur),
            bad=jnp.where(me, what, es.bad),
            over=es.over | invalid,
        )
        before = es.mistakes
        es = run_turn(es, params)
        reward = (before - es.mistakes).astype(dur.dtype) - cost * dur
        # the time of the next decision; at the end, of the last completion (finite)
        now = jnp.where(es.over, es.loop.clock, es.turn.now).astype(dur.dtype)
        info = {"duration": dur, "measurements": es.loop.done, "time": now, "invalid": invalid}
        return observe(es, params), es, reward, es.over, info

    def observation_space(p: Params | None = None):
        obs, _ = jax.eval_shape(reset_env, jax.random.PRNGKey(0), params if p is None else p)
        return _observation_space(obs, J, M, T)

    refuse, records = _refusal(spec, A, records_of)
    return SearchEnv(
        spec=spec,
        sim=sim,
        default_params=params,
        cost=float(cost),
        estimate=estimate,
        reset=reset_env,
        step=_auto_reset(step_env, reset_env),
        step_env=step_env,
        records=records,
        refuse=refuse,
        policy_action=policy_action,
        action_space=lambda params=None: Discrete(A),
        observation_space=observation_space,
        image=image,
        observe=observe,
        num_actions=A,
        random_action=lambda key, obs: random_action(key, obs.action_mask),
    )


def _check_args(spec: Spec, params: Params | None, cost, estimate: str) -> Params:
    """make_env's arguments checked (one line each); returns the params (the defaults
    where None)."""
    if spec.estimate is None:
        raise ValueError("make_env needs one estimate (spec.estimate 'policy' or 'llr')")
    if estimate not in ESTIMATES:
        raise ConfigError("estimate", estimate, ", ".join(ESTIMATES))
    try:
        ok = bool(np.isfinite(cost) and cost >= 0)
    except TypeError:
        ok = False
    if not ok:
        raise ConfigError("cost", cost, "a finite number >= 0 (the price of a time unit)")
    if params is None:
        from nats_jax.config import make_params

        params = make_params()
    checks.params_check(spec, params)  # raises where the params break make's rules
    return params


def _auto_reset(step_env: Callable, reset_env: Callable) -> Callable:
    def step(key, es: EnvState, action, params: Params):
        """step_env, and a fresh trial from `key` where the trial is done (gymnax)."""
        obs, es, reward, done, info = step_env(key, es, action, params)
        obs_r, es_r = reset_env(key, params)
        pick = lambda r, x: jax.tree.map(lambda u, v: jnp.where(done, u, v), r, x)  # noqa: E731
        return pick(obs_r, obs), pick(es_r, es), reward, done, info

    return step


def _refusal(spec: Spec, A: int, records_of: Callable):
    """(refuse, records): `refuse(state)` raises ActionError (one line) for a flagged
    trial of any batch shape; `records(state)` refuses first where the state is
    concrete (inside jit it cannot: call `refuse` on the result)."""

    def refuse(es: EnvState):
        checks.refuse(spec, np.asarray(es.loop.check), actions=A, who="step was given")

    def records(es: EnvState) -> Record:
        if not isinstance(es.loop.check, jax.core.Tracer):
            refuse(es)
        return records_of(es)

    return refuse, records


def _action(action) -> jax.Array:
    """int32 () of an action index; TypeError (one line, at trace time) for a dtype that
    is not an integer (a float, a bool) or a shape that is not ()."""
    dtype, shape = jnp.result_type(action), jnp.shape(action)
    if not jnp.issubdtype(dtype, jnp.integer) or dtype == jnp.bool_:
        raise TypeError(
            f"action: dtype {dtype}; allowed: an integer action index (int32 (), e.g. "
            f"jnp.argmax(logits)); a float or bool action is not rounded"
        )
    if shape != ():
        raise TypeError(f"action: shape {shape}; allowed: one action index of shape ()")
    return jnp.asarray(action).astype(jnp.int32)


def _mistakes(sim: Simulator, estimate: str):
    """(state, records of the advance, pooled (stats, belief, clip), params) -> int32 ():
    the cells the environment's estimate gets wrong after an advance: "metrics", from
    the last record's fraction right (exact: an integer over M); "sbl", SBL's support
    estimate of the sensor's posterior of the pooled data (the pooled belief where the
    policy's belief is that posterior)."""
    M = sim.spec.M
    if estimate == "metrics":

        def from_records(s, rec, pooled, params):
            rec = rec if sim.spec.mode == "sync" else jax.tree.map(lambda x: x[None], rec)
            valid = rec.agent >= 0
            last = jnp.argmax(jnp.where(valid, jnp.arange(valid.shape[0]), -1))
            return (M - jnp.round(rec.partial[last] * M)).astype(jnp.int32)

        return from_records
    belief_fn = getattr(sim.policy.belief, "__wrapped__", sim.policy.belief)
    reuse = belief_fn is sim.model.posterior and not sim.clip_belief

    def from_sbl(s, rec, pooled, params):
        stats, belief, _ = pooled
        post = belief if reuse else sim.model.posterior(*stats, params)
        est = sbl.support_estimate(sim.model.mean(post))
        return jnp.sum(est != (s.beta > 0), dtype=jnp.int32)

    return from_sbl


def _observer(sim: Simulator, T: int):
    # The observation's posterior is the pooled belief the loop has computed where the
    # agent sees the pooled data and the policy's belief is the sensor's posterior.
    belief_fn = getattr(sim.policy.belief, "__wrapped__", sim.policy.belief)
    reuse = sim.visible == "pooled" and belief_fn is sim.model.posterior
    build = observation(sim.spec, sim.sensor)

    def observe(es: EnvState, params: Params, agent=None) -> Observation:
        s = es.loop
        j = jnp.argmax(es.left).astype(jnp.int32) if agent is None else jnp.int32(agent)
        view, belief = sim.view(s, j, es.turn.now, es.pooled, T)
        post = belief if reuse else sim.model.posterior(*view.stats, params)
        return build(view, post, params, s.done, key=es.turn.key[j], belief=belief)

    return observe


def observation(spec: Spec, sensor):
    """f(view, post, params, t, key=None, belief=None) -> Observation: the observation
    of a deciding agent from its `View`, `post` the sensor's posterior of its data
    (`sensor.model.posterior(*view.stats, params)`, what a policy's belief is handed for
    the SBL policies), t the measurements completed (a policy deciding from a View does
    not know it: pass an estimate), key and belief as the environment's. The
    environment builds its observations with it, so a policy that decides from a View
    (`nats_jax.types.Policy`, in `nats-sim`) reads what a learner read in training;
    `make_image(spec, sensor)` turns it into the image."""
    model = sensor.model

    def build(view: View, post, params: Params, t, key=None, belief=None) -> Observation:
        var = post[1] if post[1].ndim == 1 else jnp.diagonal(post[1])
        return Observation(
            agent=jnp.asarray(view.agent, jnp.int32),
            pos=jnp.asarray(view.pos, jnp.int32),
            count=jnp.asarray(view.count, jnp.int32),
            t=jnp.asarray(t, jnp.int32),
            mean=model.mean(post),
            var=var,
            action_mask=sensor.valid_actions(view.agent, view.pos, params),
            stats=view.stats,
            clip=view.clip,
            key=key,
            belief=belief,
        )

    return build


def random_action(key, valid):
    """A uniform draw among the valid actions `valid` (bool (A,): an observation's
    `action_mask`, or a mask the learner narrowed) from one random integer: the u-th
    valid action, u uniform below their number; -1 where none is valid (an invalid
    action: `step` reports it and ends the episode, never a silent one). The u-th is
    found in blocks of about sqrt(A) actions (the block, then the action in it), so a
    draw costs O(A) where a draw per action (a masked `jax.random.categorical`) costs
    more than an event of the trial on CPU."""
    A = valid.shape[0]
    B = max(int(np.ceil(np.sqrt(A))), 1)
    v = jnp.zeros(B * B, jnp.int32).at[:A].set(valid.astype(jnp.int32)).reshape(B, B)
    per = jnp.sum(v, axis=1)
    upto = jnp.cumsum(per)  # valid actions up to the end of each block
    u = jax.random.randint(key, (), 0, jnp.maximum(upto[-1], 1))
    blk = jnp.argmax(upto > u)
    inner = u - (upto[blk] - per[blk])  # its rank inside the block
    a = blk * B + jnp.argmax(jnp.cumsum(v[blk]) > inner)
    return jnp.where(upto[-1] > 0, a, -1).astype(jnp.int32)


def _bookkeeping(spec: Spec):
    """The environment's record keeping: writing an advance's records, whether a trial
    has tasks left."""
    T = spec.T

    def write(es: EnvState, done0, rec: Record) -> EnvState:
        """Writes an advance's valid records at rows done0..."""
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

        return es._replace(records=jax.tree.map(put, es.records, rec))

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


def make_image(spec: Spec, sensor):
    """Observation -> (n2, n1, C) float image (see below) of `spec`'s observations with
    `sensor` (the environment's `image`; a policy that decides from a View builds the
    same image with `observation` and this)."""
    M, T = spec.M, spec.T
    A = int(sensor.table.any_valid.shape[0])
    # The image's per-cell action channels: the valid actions standing at each cell;
    # where the table has c actions per cell in cell order (the pyramid's 4 directions),
    # one channel per direction, else the share of the cell's actions that are valid.
    at = np.asarray(sensor.table.pos)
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
            chans += list(obs.action_mask.reshape(M, per).astype(f).T)
        else:
            mask = obs.action_mask.astype(f)
            share = jnp.zeros(M, f).at[at_j].add(mask) / n_at.astype(f)
            chans.append(share)
        return jnp.stack(chans, axis=-1).reshape(spec.n2, spec.n1, len(chans))

    return image


def _observation_space(obs: Observation, J: int, M: int, T: int) -> dict:
    """{field: Box} of every field of `obs` (abstract shapes): the arrays with their
    bounds; the sensor's statistics, the clip evidence and the belief as pytrees of
    unbounded Boxes (None where the observation has none); the key a uint32 Box."""
    f = jnp.result_type(float)
    A = obs.action_mask.shape[0]
    free = lambda x: Box(-jnp.inf, jnp.inf, tuple(x.shape), x.dtype)  # noqa: E731
    tree = lambda x: None if x is None else jax.tree.map(free, x)  # noqa: E731
    return {
        "agent": Box(0, J - 1, (), jnp.int32),
        "pos": Box(0, M - 1, (), jnp.int32),
        "count": Box(0, T, (), jnp.int32),
        "t": Box(0, T, (), jnp.int32),
        "mean": Box(-jnp.inf, jnp.inf, (M,), f),
        "var": Box(0.0, jnp.inf, (M,), f),
        "action_mask": Box(0, 1, (A,), jnp.bool_),
        "stats": tree(obs.stats),
        "clip": tree(obs.clip),
        "key": Box(0, 2**32 - 1, tuple(obs.key.shape), obs.key.dtype),
        "belief": tree(obs.belief),
    }


def as_gymnax(env: SearchEnv):
    """`env` as a `gymnax.environments.environment.Environment` (the `rl` extra), so
    gymnax's wrappers (LogWrapper, ...) and PureJaxRL-style learners run on it.

    Observations are dicts {"observation": `env.image` (n2, n1, C), "action_mask": bool
    (A,)} in a `spaces.Dict` (PettingZoo's action-masking convention: a masked learner
    reads obs["action_mask"], an unmasked one obs["observation"]; gymnax's
    FlattenObservationWrapper needs one array, so it does not apply). Actions are a
    Discrete(A), the state the EnvState, the params nats_jax's Params. Its `step` is the
    installed gymnax's `Environment.step` (gymnax 1.1: six values, obs, state, reward,
    terminated, truncated, info; its `step_env` five, as `SearchEnv.step`); an episode
    ends when the trial does (terminated; never truncated)."""
    from gymnax.environments import environment, spaces

    def observe(obs: Observation):
        return {"observation": env.image(obs), "action_mask": obs.action_mask}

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
            return observe(obs), state

        def step_env(self, key, state, action, params):
            obs, state, reward, done, info = env.step_env(key, state, action, params)
            return observe(obs), state, reward, done, info

        def is_truncated(self, state, params):
            return jnp.bool_(False)

        def is_terminated(self, state, params):
            return state.over

        def action_space(self, params=None):
            return spaces.Discrete(env.num_actions)

        def observation_space(self, params=None):
            obs, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), env.default_params)
            shape = jax.eval_shape(env.image, obs).shape
            return spaces.Dict(
                {
                    "observation": spaces.Box(-jnp.inf, jnp.inf, shape, jnp.result_type(float)),
                    "action_mask": spaces.Box(0, 1, (env.num_actions,), jnp.bool_),
                }
            )

    return GymnaxSearch()


def as_jaxmarl(env: SearchEnv, params: Params | None = None):
    """`env` as a JaxMARL `MultiAgentEnv` (the `rl` extra), sync mode only: every agent
    that decides in a round acts at once. `reset(key)`, `step(key, state, actions)` with
    actions {"agent_0": int32 (), ...} (JaxMARL's signatures: five values from `step`,
    auto-reset on dones["__all__"]), params fixed (`params`, default env.default_params).

    Observations {"agent_j": `env.image` of agent j's observation}; `get_avail_actions`
    {"agent_j": its action_mask}; rewards the team reward for each agent; dones
    {"agent_j": the trial is over or agent j takes no further task (failed, or the T
    measurements are all taken), "__all__": the trial is over}. The actions of agents
    that do not decide in the round are ignored; an invalid action ends the episode as
    in `SearchEnv.step` (info["invalid"] (J,) says whose). Async mode (one agent decides
    per step, turn-based) is refused: use `SearchEnv.step` or `as_gymnax` there.

    Today a round's decisions are `env.step_env` of each deciding agent in index order
    (the environment's turn-based sync step); the adapter holds no other logic."""
    spec = env.spec
    if spec.mode != "sync":
        raise ConfigError(
            "sim.mode", spec.mode, "sync for as_jaxmarl (async is turn-based: one agent "
            "decides per step; use SearchEnv.step or as_gymnax)",
        )  # fmt: skip
    from jaxmarl.environments.multi_agent_env import MultiAgentEnv
    from jaxmarl.environments.spaces import Box as MarlBox
    from jaxmarl.environments.spaces import Discrete as MarlDiscrete

    params = env.default_params if params is None else params
    J = spec.J

    class JaxMARLSearch(MultiAgentEnv):
        def __init__(self):
            super().__init__(num_agents=J)
            self.search, self.params = env, params
            obs, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), params)
            shape = jax.eval_shape(env.image, obs).shape
            box = MarlBox(-jnp.inf, jnp.inf, shape, jnp.result_type(float))
            self.observation_spaces = {a: box for a in self.agents}
            self.action_spaces = {a: MarlDiscrete(env.num_actions) for a in self.agents}

        @property
        def name(self) -> str:
            return f"nats_jax-{spec.policy}-{spec.n1}x{spec.n2}"

        @property
        def agent_classes(self) -> dict:
            return {"agents": list(self.agents)}

        def reset(self, key):
            _, es = env.reset(key, params)
            return self.get_obs(es), es

        def get_obs(self, es: EnvState):
            return {a: env.image(env.observe(es, params, j)) for j, a in enumerate(self.agents)}

        def get_avail_actions(self, es: EnvState):
            return {a: env.sim.valid_actions(es.loop, j, params) for j, a in enumerate(self.agents)}

        def step_env(self, key, es: EnvState, actions):
            go, reward = es.left, jnp.zeros((), jnp.result_type(float))
            invalid = jnp.zeros(J, bool)
            for j, a in enumerate(self.agents):  # the round's deciders, in index order
                _, nxt, r, _, info = env.step_env(key, es, actions[a], params)
                es = jax.tree.map(lambda u, v, g=go[j]: jnp.where(g, u, v), nxt, es)
                reward = reward + jnp.where(go[j], r, 0.0)
                invalid = invalid.at[j].set(go[j] & info["invalid"])
            dones = {a: es.over | ~es.left[j] for j, a in enumerate(self.agents)}
            dones["__all__"] = es.over
            info = {"invalid": invalid, "measurements": jnp.full(J, es.loop.done)}
            return self.get_obs(es), es, {a: reward for a in self.agents}, dones, info

    return JaxMARLSearch()
