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
`as_jaxmarl(env)` a JaxMARL `MultiAgentEnv` (sync mode: the round's agents at once).

A trial pauses wherever an agent must decide: every agent at time 0, then (async) the
agent whose task completes, one agent per step (turn-based, as PettingZoo's AEC), or
(sync) every agent of a round at once, one joint step of (J,) actions (entries of agents
not deciding ignored; the observation then has a leading (J,) axis). `step` applies the
decisions and runs the events up to the next decision point, or to the end of the
trial; `key` is only used to reset when the trial is done (auto-reset, computed only
where some environment of a vmapped batch is done: `_auto_reset`), the trial's own
randomness comes from its key streams (model §9), so a trial is the same whoever
decides. `step_env` is the same step without the reset; a step of a done trial does
nothing (reward 0).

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
minus `cost` times the chosen tasks' durations (travel and sensing time). Before any
measurement the estimate is empty, so the mistakes start at k and an episode's return
is k - (mistakes at the end) - cost x (the summed durations). `done` when no decision
remains: all of the trial's events have run (`simulate.n_steps`: all T measurements
completed, or every agent failed).

The closed loop is this environment plus `policy_action`: `nats_jax.make`'s step is
`policy_action(observe(point))` then `transition`, the one-event step of `core` (the
verdict of the actions, commit, then the phases complete, deliver, record of
`nats_jax.simulate.Simulator`); `step_env` is `transition` and then empty ones until
an agent must decide. A plain loop of `policy_action` and `step_env` gives
`nats_jax.make(spec, params).rollout`'s records bit for bit (tested).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import checks, sbl
from nats_jax.schema import ConfigError
from nats_jax.simulate import (  # the one step and its observation (the closed loop's too)
    Observation,
    Observe,
    Point,
    PolicyAction,
    Record,
    Simulator,
    State,
    Turn,
    core,
    n_steps,
    observation,  # noqa: F401  (public here: the observation a deployed policy builds)
    visible_source,
)
from nats_jax.types import Params, Spec


class EnvState(NamedTuple):
    """The paused trial (`Point`) and what the environment keeps beside it."""

    loop: State  # the event loop's state (nats_jax.simulate.State)
    turn: Turn  # the decisions pending (Point.turn)
    pooled: Any  # the pooled data at the turn (Point.pooled)
    records: Record  # (n_steps[, J], ...) the records of the events run (rows < event)
    event: jax.Array  # int32 () events (sync: rounds) run
    agents: jax.Array  # int32 () the trial's Params.n_agents (where its records start)
    mistakes: jax.Array  # int32 () cells the environment's estimate gets wrong now
    over: jax.Array  # bool () no decision remains (or an invalid action ended it): done


# ---- the contracts of the callable fields (`Core`, `SearchEnv`) ----------------------
# Sync mode: actions (J,), observations (J,)-leading; async: one int32 () action.
class Reset(Protocol):
    """reset(key, params) -> (Observation, EnvState): a fresh trial of key (2,) run to its
    first decision."""

    def __call__(self, key: jax.Array, params: Params) -> tuple[Observation, EnvState]: ...


class EnvStep(Protocol):
    """step(key, state, action, params) -> (obs, state, reward, done, info): the deciding
    agent(s) take `action`, events run to the next decision; reward (), done bool (),
    info {"duration", "measurements", "time", "invalid"}; key is only used to reset."""

    def __call__(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: Params
    ) -> tuple: ...


class Records(Protocol):
    """records(state) -> Record (T, ...): the completed measurements' records in
    completion order."""

    def __call__(self, state: EnvState) -> Record: ...


class Refuse(Protocol):
    """refuse(state) -> None: ActionError (one line) for a trial of `state` (any batch
    shape) flagged by an invalid action or bad params."""

    def __call__(self, state: EnvState) -> None: ...


class ActionSpace(Protocol):
    """action_space(params=None) -> Discrete(A): each agent's actions."""

    def __call__(self, params: Params | None = None) -> Discrete: ...


class ObservationSpace(Protocol):
    """observation_space(params=None) -> {field: Box (or a pytree of them)}: the
    observation's 11 fields, abstract shapes (default params: the environment's)."""

    def __call__(self, params: Params | None = None) -> dict: ...


class Image(Protocol):
    """image(obs) -> (n2, n1, C) float (sync: (J,)-leading): the observation as an image
    (`make_image`)."""

    def __call__(self, obs: Observation) -> jax.Array: ...


class RandomAction(Protocol):
    """random_action(key, obs) -> int32 () (sync: (J,)): uniform over obs.action_mask,
    -1 where it is empty (see `random_action`)."""

    def __call__(self, key: jax.Array, obs: Observation) -> jax.Array: ...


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
    """A spec's environment (model §14): pure functions, nothing jitted. In sync mode
    actions are (J,) and observations (J,)-leading (the round's joint step)."""

    spec: Spec
    sim: Simulator  # the event loop whose phases it runs
    default_params: Params
    cost: float  # reward's price of one unit of task time
    estimate: str  # what the reward scores: "sbl" or "metrics" (see `make_env`)
    reset: Reset  # a fresh trial, to its first decision
    step: EnvStep  # one decision's step, auto-reset where the trial is done (gymnax)
    step_env: EnvStep  # the same without the auto-reset
    records: Records  # the records (refuses a flagged trial where the state is concrete)
    refuse: Refuse  # the refusal of a flagged trial
    policy_action: PolicyAction  # spec.policy's decision(s)
    action_space: ActionSpace
    observation_space: ObservationSpace
    image: Image
    observe: Observe  # the view of the deciding agent(s) of an EnvState
    num_actions: int
    random_action: RandomAction  # a uniform valid action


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
    sync = spec.mode == "sync"
    agents = jnp.arange(J)
    c = core(sim)
    n = n_steps(spec)
    wrong = _mistakes(sim, estimate)
    image = make_image(spec, sim.sensor)

    def transition(es: EnvState, action, params: Params):
        """One event (sync: round) of the loop (`Core.transition`); its record goes to
        row `event`, as the closed loop's scan puts it."""
        p, rec, dur = c.transition(es, action, params)
        row = (jnp.arange(n) == es.event).reshape
        records = jax.tree.map(
            lambda b, r: jnp.where(row((n,) + (1,) * r.ndim), r[None], b), es.records, rec
        )
        live = jnp.any(rec.agent >= 0)  # an empty event (every agent failed) scores nothing
        now = wrong(p.loop, rec, p.pooled, params)
        es = EnvState(
            *p, records=records, event=es.event + 1, agents=es.agents,
            mistakes=jnp.where(live, now, es.mistakes), over=es.over,
        )  # fmt: skip
        return es, dur

    def to_decision(es: EnvState, params: Params):
        """Runs events until an agent must decide or all of the trial's events have run
        (a while loop that runs no event otherwise, so under vmap no trial pays for
        another's branch)."""

        def cond(e):
            return ~e.over & ~jnp.any(e.turn.go) & (e.event < n)

        es = jax.lax.while_loop(cond, lambda e: transition(e, c.no_action, params)[0], es)
        return es._replace(over=es.over | (es.event >= n))

    def reset_env(key, params: Params):
        es = to_decision(_first_state(sim, c.start(key, params), params), params)
        return c.observe(es, params), es

    def step_env(key, es: EnvState, action, params: Params):
        """The deciding agent(s) take `action` (async: int32 (); sync: (J,)); events run
        to the next decision point. An invalid action (out of range, or outside the
        agent's action_mask) ends the episode with no task taken (see the module)."""
        del key  # the trial's randomness is its own (model §9)
        a = jnp.broadcast_to(_action(action, (J,) if sync else ()), (J,))
        s, go = es.loop, es.turn.go & ~es.over
        what = _verdicts(sim, s, es.turn.agent, a, params)
        invalid = jnp.any(go & (what != checks.OK))
        check = checks.params_check(spec, params)  # params given to this step
        check = jnp.where(s.check[0] == checks.OK, check, s.check)  # the first flag kept
        check = checks.merge(check, what, go, s.done, agents, a)
        es = es._replace(loop=s._replace(check=check))
        before = es.mistakes
        nxt, dur = transition(es, a, params)
        # A trial that is over, or whose action is invalid, takes no task and runs no
        # event: its state is kept (selected before the events that follow, so the
        # select fuses with the transition's writes), and the episode ends.
        stay = invalid | es.over
        es = jax.tree.map(lambda u, v: jnp.where(stay, u, v), es, nxt)
        es = to_decision(es._replace(over=es.over | invalid), params)
        dur = jnp.where(stay, 0.0, dur)
        reward = (before - es.mistakes).astype(dur.dtype) - cost * jnp.sum(dur)
        # the time of the next decision; at the end, of the last completion (finite)
        now = jnp.where(es.over, es.loop.clock, es.turn.now).astype(dur.dtype)
        info = {
            "duration": dur if sync else jnp.sum(dur),
            "measurements": es.loop.done,
            "time": now,
            "invalid": invalid,
        }
        return c.observe(es, params), es, reward, es.over, info

    maybe_reset = _auto_reset(reset_env)

    def step(key, es: EnvState, action, params: Params):
        """step_env, and a fresh trial from `key` where the trial is done (gymnax); the
        reset is computed only where needed (`_auto_reset`)."""
        obs, es, reward, done, info = step_env(key, es, action, params)
        obs, es = maybe_reset(key, done, obs, es, params)
        return obs, es, reward, done, info

    refuse, records = _refusal(sim, A)
    return SearchEnv(
        spec=spec,
        sim=sim,
        default_params=params,
        cost=float(cost),
        estimate=estimate,
        reset=reset_env,
        step=step,
        step_env=step_env,
        records=records,
        refuse=refuse,
        policy_action=c.policy_action,
        action_space=lambda params=None: Discrete(A),
        observation_space=_observation_space(reset_env, params, J, M, T),
        image=jax.vmap(image) if sync else image,
        observe=c.observe,
        num_actions=A,
        random_action=_random_actions(sync, J),
    )


def _verdicts(sim, s, agent, a, params: Params):
    """int32 (J,) `checks.verdict` of each agent's action a (J,) where it stands; async:
    only the deciding `agent`'s, broadcast (no other agent's action is taken)."""
    J = sim.spec.J

    def verdict(j):
        return checks.verdict(sim.valid_actions(s, j, params), a[j])

    if sim.spec.mode == "sync":
        return jax.vmap(verdict)(jnp.arange(J))
    return jnp.broadcast_to(verdict(agent), (J,))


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


def _auto_reset(reset: Reset):
    """(key, done, obs, state, params) -> (obs, state): `reset(key, params)` where
    `done`, else (obs, state) unchanged, computing the reset only when it is needed.

    Alone, a `lax.cond` on done; under vmap (a batch of environments) a cond turns into a
    select that computes the reset for every environment at every step (about 2.7x the
    step's cost on 8 x 8). Its batching rule (`jax.custom_batching.custom_vmap`) instead
    computes the batch's resets under one `lax.cond(jnp.any(done))` and keeps them where
    done (jumanji's vmapped auto-reset), so a step pays for a reset only where some
    environment of the batch has finished. Same values either way (tested)."""

    @jax.custom_batching.custom_vmap
    def maybe_reset(key, done, obs, es, params):
        return jax.lax.cond(done, lambda: reset(key, params), lambda: (obs, es))

    @maybe_reset.def_vmap
    def rule(axis_size, in_batched, key, done, obs, es, params):
        def lift(x, b):  # every argument on the batch axis
            return x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))

        key, done, obs, es, params = jax.tree.map(
            lift, (key, done, obs, es, params), tuple(in_batched)
        )

        def fresh():
            new = jax.vmap(reset)(key, params)
            keep = lambda u, v: jnp.where(done.reshape((-1,) + (1,) * (u.ndim - 1)), u, v)  # noqa: E731
            return jax.tree.map(keep, new, (obs, es))

        out = jax.lax.cond(jnp.any(done), fresh, lambda: (obs, es))
        return out, jax.tree.map(lambda _: True, out)

    return maybe_reset


def _refusal(sim: Simulator, A: int) -> tuple[Refuse, Records]:
    """(refuse, records): `refuse(state)` raises ActionError (one line) for a flagged
    trial of any batch shape; `records(state)`, the records of the completed
    measurements in completion order (T, ...) as `nats_jax.make`'s
    (`Simulator.finish_records` of the events' records), refuses first where the state
    is concrete (inside jit it cannot: call `refuse` on the result)."""

    def refuse(es: EnvState):
        checks.refuse(sim.spec, np.asarray(es.loop.check), actions=A, who="step was given")

    def records(es: EnvState) -> Record:
        if not isinstance(es.loop.check, jax.core.Tracer):
            refuse(es)
        return sim.finish_records(es.records, es.agents)

    return refuse, records


def _random_actions(sync: bool, J: int) -> RandomAction:
    """`SearchEnv.random_action`: `random_action` of the observation's action mask (sync:
    one per agent, from J keys split off `key`)."""

    def draw(key, obs: Observation):
        if sync:
            return jax.vmap(random_action)(jax.random.split(key, J), obs.action_mask)
        return random_action(key, obs.action_mask)

    return draw


def _action(action, shape: tuple) -> jax.Array:
    """int32 `shape` of action indices (() async, (J,) sync); TypeError (one line, at
    trace time) for a dtype that is not an integer (a float, a bool) or another shape."""
    dtype = jnp.result_type(action)
    if not jnp.issubdtype(dtype, jnp.integer) or dtype == jnp.bool_:
        raise TypeError(
            f"action: dtype {dtype}; allowed: an integer action index (int32 (), e.g. "
            f"jnp.argmax(logits)); a float or bool action is not rounded"
        )
    if jnp.shape(action) != shape:
        what = "one action index of shape ()" if shape == () else f"one per agent, {shape}"
        raise TypeError(f"action: shape {jnp.shape(action)}; allowed: {what}")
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
    reuse = sim.belief_is_posterior

    def from_sbl(s, rec, pooled, params):
        stats, belief, _ = pooled
        post = belief if reuse else sim.model.posterior(*stats, params)
        est = sbl.support_estimate(sim.model.mean(post))
        return jnp.sum(est != (s.beta > 0), dtype=jnp.int32)

    return from_sbl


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


def _first_state(sim: Simulator, p: Point, params: Params) -> EnvState:
    """The EnvState of a trial's first Point, before its first event runs."""
    n = n_steps(sim.spec)
    _, rec0 = jax.eval_shape(lambda: sim.advance(p.loop, params))[:2]
    return EnvState(
        *p,
        records=jax.tree.map(lambda x: jnp.zeros((n,) + x.shape, x.dtype), rec0),
        event=jnp.int32(0),
        agents=jnp.asarray(params.n_agents, jnp.int32),
        mistakes=jnp.sum(p.loop.beta > 0, dtype=jnp.int32),  # the empty estimate's
        over=jnp.bool_(False),
    )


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


def _observation_space(reset: Reset, default: Params, J: int, M: int, T: int) -> ObservationSpace:
    """`SearchEnv.observation_space`: {field: Box} of every field of the observation
    `reset` returns with params (None: `default`) (abstract shapes; sync: each with a
    leading (J,) axis): the arrays with their bounds; the sensor's statistics, the clip
    evidence and the belief as pytrees of unbounded Boxes (None where the observation has
    none); the key a uint32 Box."""

    def observation_space(params: Params | None = None) -> dict:
        p = default if params is None else params
        obs, _ = jax.eval_shape(reset, jax.random.PRNGKey(0), p)
        return _spaces(obs, J, M, T)

    return observation_space


def _spaces(obs: Observation, J: int, M: int, T: int) -> dict:
    f = jnp.result_type(float)
    lead = tuple(obs.agent.shape)
    A = obs.action_mask.shape[-1]
    free = lambda x: Box(-jnp.inf, jnp.inf, tuple(x.shape), x.dtype)  # noqa: E731
    tree = lambda x: None if x is None else jax.tree.map(free, x)  # noqa: E731
    return {
        "agent": Box(0, J - 1, lead, jnp.int32),
        "pos": Box(0, M - 1, lead, jnp.int32),
        "count": Box(0, T, lead, jnp.int32),
        "t": Box(0, T, lead, jnp.int32),
        "mean": Box(-jnp.inf, jnp.inf, lead + (M,), f),
        "var": Box(0.0, jnp.inf, lead + (M,), f),
        "action_mask": Box(0, 1, lead + (A,), jnp.bool_),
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
    ends when the trial does (terminated; never truncated). Async mode only: a sync
    round's decisions are one joint step of (J,) actions, which is `as_jaxmarl`'s form."""
    if env.spec.mode != "async":
        raise ConfigError(
            "sim.mode", env.spec.mode, "async for as_gymnax (a sync round is one joint "
            "step of every agent's action: use as_jaxmarl, or SearchEnv.step with (J,) actions)",
        )  # fmt: skip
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
    {"agent_j": the trial is over or agent j does not decide in the next round (failed,
    or the T measurements are all taken), "__all__": the trial is over}. The actions of
    agents that do not decide in the round are ignored; an invalid action ends the
    episode as in `SearchEnv.step` (info["invalid"] (J,): the agent whose action it was,
    the lowest index if several). Async mode (one agent decides per step, turn-based) is
    refused: use `SearchEnv.step` or `as_gymnax` there.

    A round's decisions are one `env.step_env` call with the (J,) actions (the
    environment's joint sync step); the adapter holds no other logic."""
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
            shape = jax.eval_shape(env.image, obs).shape[1:]  # one agent's image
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
            obs, es = env.reset(key, params)
            return self.split(obs), es

        def split(self, obs: Observation):
            images = env.image(obs)  # (J, n2, n1, C)
            return {a: images[j] for j, a in enumerate(self.agents)}

        def get_obs(self, es: EnvState):
            return self.split(env.observe(es, params))

        def get_avail_actions(self, es: EnvState):
            return {a: env.sim.valid_actions(es.loop, j, params) for j, a in enumerate(self.agents)}

        def step_env(self, key, es: EnvState, actions):
            a = jnp.stack([jnp.asarray(actions[name]) for name in self.agents])
            obs, es, reward, done, info = env.step_env(key, es, a, params)
            whose = info["invalid"] & (jnp.arange(J) == es.loop.check[2])
            dones = {name: done | ~es.turn.go[j] for j, name in enumerate(self.agents)}
            dones["__all__"] = done
            info = {"invalid": whose, "measurements": jnp.full(J, info["measurements"])}
            return self.split(obs), es, {name: reward for name in self.agents}, dones, info

    return JaxMARLSearch()
