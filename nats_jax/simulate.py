"""Asynchronous multi-agent event loop with masked updates (model §6) and metrics (model §8).

One trial is a pure function of its key: `init` draws the signal and sets every agent
due to start at time 0, then `step` is scanned over events (the first ones are the
agents' start events, their first decisions). `make(spec, params)` returns these pure
functions as an `Env` (gymnax / jumanji style); the host runner (`nats_jax.runner`,
compiled programs in `nats_jax.programs`) and the episode trace (`nats_jax.trace`) use
it, as can your own code:

    env = make(spec, params)
    state, records = jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))(keys, params)

Async (default): event e completes the task of the agent with the earliest finish
time (ties: lowest index). Its measurement is visible to itself at once and to agent
i at finish + latency unless dropped (probability p_drop, per receiver). The agent
then decides from the data visible to it now, until T measurements are done or under
way. Travel timing (speed) makes durations sense_time * (1 + U(-jitter, jitter)) +
distance / speed. Failures: an agent stops for good at its failure time; a task that
would end after it is lost, and the others carry on.

Sync: a round completes every agent's task; all wait for the slowest and for the
round's data to arrive (round end = last finish + latency), then the agents decide
together, each from the data that reached it (drops still apply). Agents 0..r-1 take
the last r tasks when fewer than J remain.

Metrics are recorded after every completed measurement, in completion order (ties in
a sync round by agent index), from the pooled data of all agents: model §8, or with
`spec.estimate == "llr"` the likelihood-ratio estimate of `nats_jax.llr` (it changes
what is scored, never a decision).
"""

from __future__ import annotations

import enum
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from nats_jax import checks, loop, motion, schema
from nats_jax.policies import build
from nats_jax.sensing import History, Sensor
from nats_jax.types import Empty, Params, Policy, Spec, View
from nats_jax.world import Grid, make_grid, sample_signal, sample_weighted


class State(NamedTuple):
    """Per-trial carry. J agents, T measurements, Q slots per reading (the sensor's),
    M cells. `sums` are the sensor's running statistics (`BeliefModel.empty`: e.g.
    `CellStats` (M,) each; `EMPTY` for a sensor that gathers its statistics from the
    history).

    `clip`, `rx` and `log` belong to the loop's components (`nats_jax.loop`) and are
    `EMPTY` (`nats_jax.types.Empty`) where the component keeps nothing: the pooled clip
    evidence (the llr estimate, or a belief that reads it: `Policy.clip`, e.g.
    nats_exact), every agent's received sums (decisions read them: visible "received")
    and the measurement log (visible "history", a sensor without running sums, or
    `keep_history`).
    """

    key: jax.Array  # (len(Stream), 2) the trial key's streams (`streams`)
    beta: jax.Array  # (M,) true signal
    finish: jax.Array  # (J,) finish time of the current task (inf: idle for good)
    action: jax.Array  # int32 (J,) current task's action index
    pos: jax.Array  # int32 (J,) cell the agent stands on (where it last sensed from)
    count: jax.Array  # int32 (J,) decisions made by each agent
    travel: jax.Array  # (J,) metres travelled so far (completed tasks)
    leg: jax.Array  # (J,) metres of the current task's move, counted when it completes
    fail: jax.Array  # (J,) time the agent stops for good (inf: never)
    done: jax.Array  # int32 () measurements completed
    sums: Any  # the sensor's running statistics of all completed measurements (pooled)
    clip: jax.Array | Empty  # (M,) pooled clip evidence of one-sided readings
    #                          (llr.clip_evidence), or EMPTY
    rx: loop.Received | Empty  # what each agent has received, or EMPTY
    log: loop.Log | Empty  # the measurement history, or EMPTY
    check: jax.Array  # int32 (4,) the trial's first bad decision (checks.FIELDS); 0: none
    clock: Any = 0.0  # () time the world and the running sums were last moved to
    #                   (model §16: motion and forgetting between events)

    @property
    def history(self) -> History | None:
        """The measurement history (`nats_jax.sensing.History`; None where no log is
        kept)."""
        return None if isinstance(self.log, Empty) else self.log.history


class Record(NamedTuple):
    """Per-measurement outputs, in completion order (leading axis T)."""

    full: jax.Array  # bool: estimated support equals the true support
    partial: jax.Array  # float: fraction of cells right
    found: jax.Array  # int32: true targets inside the estimated support
    agent: jax.Array  # int32: who completed it
    action: jax.Array  # int32: its action index
    time: jax.Array  # float: completion time
    travel: jax.Array  # (J,) metres travelled per agent so far
    exposure: jax.Array  # float: model §13's risk of its position under the true targets,
    #                      sum_c [beta_c > 0] v(c, pos) (0 for an empty event)
    truth: Any = None  # uint8 (ceil(M / 8),) packed bits of the true support at the
    #                    completion (world.motion=walk; else None)
    est: Any = None  # uint8 (ceil(M / 8),) packed bits of the estimated support (walk)


class Turn(NamedTuple):
    """The decisions an event (async) or a round (sync) leaves to be taken, over the J
    agent slots: async, at most the one agent whose task completed; sync, every agent
    that takes a task in the round."""

    agent: jax.Array  # int32 () the first agent to decide (async: the one whose event it is)
    now: jax.Array  # () when they decide (sync: the round end)
    key: jax.Array  # (J, 2) each agent's decision key (async: the same for all slots)
    go: jax.Array  # bool (J,) agents that take a task now
    at: jax.Array  # bool (J,) agents whose task is set now (those not going stop where
    #                `keep` is false)
    keep: jax.Array  # bool (J,) agents at `at` that do not go keep their current task


class Stream(enum.IntEnum):
    """Named streams of a trial key, `fold_in(trial_key, stream)`: each random choice
    of a trial draws from its own stream, so no two share a key. The numbers are part of
    the results (changing one changes every trial), keep them."""

    SIGNAL = 0  # where the targets are
    FIRST_DECISION = 1  # each agent's first decision: fold_in(stream, agent)
    EVENT = 2  # event e: fold_in(stream, measurements done), split into measure, decide
    FAILURE = 3  # exponential failure times: per-agent uniforms
    MOTION = 4  # the targets' walk (model §16): fold_in(stream, measurements done)


def stream(key, name: Stream):
    """The key of stream `name` of a trial key."""
    return jax.random.fold_in(key, int(name))


def streams(key):
    """(len(Stream), 2) every stream's key of a trial key, `stream(key, name)` at row
    `name`: made once per trial (`State.key`), so a step derives no stream key."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(len(Stream)))


def _per_agent_uniform(key, J):
    """U(0, 1) per agent j from fold_in(key, j): agent j's draw does not depend on J, so
    padding the agent axis leaves every real agent's randomness unchanged."""
    return jax.vmap(lambda j: jax.random.uniform(jax.random.fold_in(key, j)))(jnp.arange(J))


VISIBLE = ("pooled", "received", "history")


def visible_source(spec: Spec, params: Params) -> str:
    """Where a deciding agent's data come from, for this cell (static per program).

    "pooled": the agent sees every completed measurement (latency 0 and no drops, or
        sync mode without drops): its data are the pooled data, so the metric's
        posterior is the decision's and is computed once per event.
    "received": running per-agent sums (drops; exact with latency 0 or in sync mode).
    "history": summed from the measurement history by arrival time (async, latency > 0).
    All three give bit-identical results where more than one applies (tested).
    """
    if spec.mode == "async" and float(params.latency) > 0:
        return "history"
    return "pooled" if float(params.p_drop) == 0 else "received"


def _check_motion(spec: Spec, policy: Policy, model):
    """model §16's static choices (the world's walk, forgetting, the policy's
    prediction) each need running sums to move: region sensing refits its dense belief
    from the history, which it cannot age cheaply. ConfigError otherwise."""
    if spec.motion not in motion.MOTIONS:
        raise schema.ConfigError("world.motion", spec.motion, ", ".join(motion.MOTIONS))
    walk = spec.motion == "walk"
    if (walk or spec.forget is not None or policy.predict is not None) and not model.running:
        key, value = ("world.motion", "walk") if walk else ("sbl.forget", spec.forget)
        raise schema.ConfigError(
            key, value, f"a sensor with running sums (not sensing={spec.sensing}; model §16)"
        )


def _exposure(spec: Spec):
    """(beta, pos) -> model §13's exposure of standing at `pos`: sum_c [beta_c > 0]
    v(c, pos), v the terrain's visibility fraction (open ground: v = 1, the number of
    targets)."""
    if spec.terrain is None:
        return lambda beta, pos: jnp.sum((beta > 0).astype(beta.dtype))
    from nats_jax.terrain import fraction_for_spec

    frac = jnp.asarray(fraction_for_spec(spec.terrain))
    return lambda beta, pos: jnp.sum(
        (beta > 0).astype(beta.dtype) * frac[:, pos].astype(beta.dtype)
    )


def _signal(spec: Spec):
    """(key, params) -> (M,) the true signal: k targets uniformly, or model §13's
    stealthy targets (weighted by how hidden each cell is)."""
    if spec.targets != "stealthy":
        return lambda key, params: sample_signal(key, spec.M, params.k, params.mu_s)
    from nats_jax.terrain import fraction_for_spec
    from nats_jax.world import stealthy_weights

    frac = fraction_for_spec(spec.terrain) if spec.terrain is not None else None
    w = jnp.asarray(stealthy_weights(frac))
    return lambda key, params: sample_weighted(key, w, params.k, params.mu_s)


class Completions(NamedTuple):
    """The measurements one step completes, in completion order: n = 1 per event
    (async) or n = J per round (sync). Everything after choosing them is one code path."""

    agent: jax.Array  # int32 (n,) whose task completes
    live: jax.Array  # bool (n,) which really complete (the others weigh 0, never arrive)
    time: jax.Array  # (n,) completion times
    key: jax.Array  # (n, 2) their measurement keys
    motion: jax.Array  # (n, 2) keys of the world's walk up to each (model §16)
    row: jax.Array  # int32 (n,) their history rows (T: none)
    n_done: Any  # int32 (n,) measurements the statistics after each count (None: all)


def _one(f):
    """f over a leading axis of length 1 without vmap: an event's one completion."""

    def g(*xs):
        out = f(*jax.tree.map(lambda x: x[0], xs))
        return jax.tree.map(lambda x: x[None], out)

    return g


class Simulator:
    """Builds the pure per-trial functions for one static spec, sensor and policy.

    The sensor (`nats_jax.sensing`) is the policy's (`Policy.sensor`): the loop asks it
    for readings, statistics and hints and never for its name. The loop's switches are
    components (`nats_jax.loop`) picked here once: what a deciding agent sees (`seen`),
    the clip evidence (`clipc`), the log (`keep`), what the metrics score (`scoring`),
    the world's walk and the sums' aging; the two modes differ only in which
    completions a step takes and which agents then decide (`_take_async`,
    `_take_sync`).
    visible: one of VISIBLE (see `visible_source`; a sensor without running sums reads
    "received" data from the history, which gives the same data); keep_history: keep
    the measurement history in the state even where decisions do not read it.
    """

    def __init__(
        self,
        spec: Spec,
        grid: Grid | None = None,
        visibility=None,
        policy: Policy | None = None,
        *,
        visible: str = "pooled",
        keep_history: bool = False,
    ):
        if visible not in VISIBLE:
            raise ValueError(f"visible={visible!r}; allowed: {', '.join(VISIBLE)}")
        self.spec = spec
        self.grid = grid if grid is not None else make_grid(spec.n1, spec.n2, spec.cell_size)
        if visibility is None and spec.terrain is not None:
            from nats_jax.terrain import for_spec

            visibility = for_spec(spec.terrain)[1]
        # The sensor loaded once, the policy built on it, their needs checked once.
        self.policy: Policy = build(spec, self.grid, visibility, policy)
        self.sensor: Sensor = self.policy.sensor
        self.model = self.sensor.model
        # A belief that reads the clip evidence (`Policy.clip`, nats_exact) is called
        # belief(*stats, params, clip), and its View carries the agent's clip sums.
        self.clip_belief = bool(self.policy.clip)
        # The policy's belief is the sensor's posterior (checks.guard keeps the function
        # as __wrapped__): the pooled belief the loop computes is then the posterior of
        # the pooled data, which the environment's observation and reward reuse.
        belief_fn = getattr(self.policy.belief, "__wrapped__", self.policy.belief)
        self.belief_is_posterior = belief_fn is self.model.posterior and not self.clip_belief
        if visible == "received" and not self.model.running:
            visible = "history"  # no running sums to keep per agent: the same data
        self.visible = visible
        _check_motion(spec, self.policy, self.model)
        self._pos = jnp.asarray(self.sensor.table.pos)
        self._parts(spec, visible, keep_history)

    def _parts(self, spec: Spec, visible: str, keep_history: bool):
        """The components and the closures chosen once for this spec."""
        clip_belief, pol = self.clip_belief, self.policy
        self.clipc = loop.clip_part(spec.estimate != "policy" or clip_belief, spec.one_sided)
        self.keep = loop.keep_part(keep_history or visible == "history" or not self.model.running)
        self.seen = loop.seen_part(
            visible, self.model, clip_belief=clip_belief, forget=spec.forget,
            cells=self.sensor.table.cells, M=spec.M,
        )  # fmt: skip
        self.world = loop.world_part(spec.motion == "walk", spec.n1, spec.n2, spec.max_steps)
        self.age = loop.aging_part(spec.forget, pol.predict, self.seen, clip_belief)
        if clip_belief:
            self.belief = lambda stats, params, clip=None: pol.belief(*stats, params, clip)
        else:
            self.belief = lambda stats, params, clip=None: pol.belief(*stats, params)

        def policy_estimate(stats, clip, params, belief=None):
            if belief is None and clip_belief:
                belief = self.belief(stats, params, clip)
            return pol.estimate(*stats, params, belief)

        self.scoring = loop.scoring(spec.estimate, policy_estimate)
        self.estimate = self.scoring.estimate  # (stats, clip, params, belief=None) -> (M,)
        self._exposure, self._signal = _exposure(spec), _signal(spec)
        if spec.mode == "async":
            self._take, self._each, self._out = self._take_async, _one, lambda r: r[0]
        else:
            self._take, self._each, self._out = self._take_sync, jax.vmap, lambda r: r

    # ---- phases -----------------------------------------------------------------
    def _measure(self, key, s: State, agent, now, params: Params, beta=None):
        """Completes `agent`'s task at `now` in the world `beta` (None: the state's): its
        action, per slot the statistics' key (`Sensor.measure`), weights w = 1/s and
        w y, the clip evidence (where kept, else EMPTY), and arrival times."""
        ko, kp = jax.random.split(key)
        beta = s.beta if beta is None else beta
        a = jnp.maximum(s.action[agent], 0)  # -1 (no task yet): masked by the caller
        var = self.policy.belief_var(params)
        cells, w, y = self.sensor.reading(ko, beta, a, params, agent, s.pos[agent], var)
        wc = self.clipc.evidence(y, w, params)
        J = self.spec.J
        dropped = _per_agent_uniform(kp, J) < params.p_drop
        arr = jnp.where(dropped, jnp.inf, now + params.latency)
        arr = jnp.where(jnp.arange(J) == agent, now, arr)
        return a, cells, w, w * y, wc, arr

    def _deliver(self, s: State, acts, cells, w, wy, wc, arr, c: Completions, params: Params):
        """Adds completed measurements (leading axis n, in order) to the pooled sums and
        the clip evidence, to every receiver's data (`seen`), and writes them to the log
        at rows `c.row` (row T and beyond: dropped). Elementwise adds in measurement
        order; the clock moves to each completion time and the sums age to it (model
        §16; no aging: unchanged). Returns (state, (pooled sums, clip) after each, on a
        leading axis n)."""

        def one(carry, x):
            sums, clip, rx, clock = carry
            cells, w, wy, wc, arr, live, time = x
            dt = jnp.where(live, time - clock, 0.0)
            sums, clip, rx = self.age(sums, clip, rx, dt, params)
            clock = jnp.where(live, time, clock).astype(clock.dtype)
            d = self.model.add(cells, w, wy)
            sums = jax.tree.map(jnp.add, sums, d)
            clip, dc = self.clipc.add(clip, cells, wc)
            return (sums, clip, self.seen.deliver(rx, d, dc, arr), clock), (sums, clip)

        (sums, clip, rx, clock), after = loop.in_order(
            one, (s.sums, s.clip, s.rx, s.clock), (cells, w, wy, wc, arr, c.live, c.time)
        )
        log = self.keep.write(s.log, c.row, loop.Log(acts, w, wy, arr, wc))
        s = s._replace(sums=sums, clip=clip, rx=rx, log=log, clock=clock)
        return s, after

    def _pooled(self, s: State, sums, n_rows, n_done=None):
        """Statistics of the first n_done measurements (None: all completed), all agents
        (`BeliefModel.pooled`)."""
        return self.model.pooled(sums, s.history, n_rows, n_done)

    def view(self, s: State, agent, now, pooled, n_rows):
        """(View, belief or None) of `agent` at `now`: what its decision reads (`seen`);
        `pooled` is the pooled data's (stats, belief, clip), and the belief is the pooled
        posterior where the agent sees all data."""
        stats, belief, clip = self.seen.view(s, agent, now, pooled, n_rows)
        view = View(stats=stats, pos=s.pos[agent], agent=agent, count=s.count[agent], clip=clip)
        return view, belief

    def choose(self, key, view: View, belief, params: Params):
        """Phase decide: the policy's action from `view` with the decision key `key`
        (its first half; the second times the task, `task`) and checks.decide's verdict."""
        kd, _ = jax.random.split(key)
        return checks.decide(self.policy, self.spec, kd, view, params, belief)

    def task(self, key, s: State, agent, a, params: Params):
        """(metres to action a's position, the task's duration) for `agent`: the
        sensor's (`Sensor.travel`), the jitter drawn from the second half of its
        decision key."""
        _, kt = jax.random.split(key)
        u = jax.random.uniform(kt, (), minval=-1.0, maxval=1.0)
        return self.sensor.travel(agent, s.pos[agent], a, params, u)

    def valid_actions(self, s: State, agent, params: Params):
        """bool (A,): the actions `agent` may take from where it stands (the sensor's,
        `Sensor.valid_actions`: a team's depend on its kind and position, model §13)."""
        return self.sensor.valid_actions(agent, s.pos[agent], params)

    def _record(self, s: State, stats, clip, belief, agent, now, params: Params, valid, beta):
        """Metrics of the pooled data after a completion against the world `beta` then;
        an event with no completion (every agent has failed) repeats them with agent -1
        and time inf. Both estimates are scored, stacked (2,) [policy, llr], where the
        spec leaves the choice to the cells (runner.run_cells keeps each cell's)."""
        ests = self.scoring.estimates(stats, clip, params, belief)
        scores = [(est == (beta > 0), est & (beta > 0)) for est in ests]
        pick = self.scoring.pick
        return Record(
            **self.world.supports(beta, ests, pick),
            full=pick([jnp.all(right) for right, _ in scores]),
            partial=pick([jnp.mean(right.astype(beta.dtype)) for right, _ in scores]),
            found=pick([jnp.sum(hit, dtype=jnp.int32) for _, hit in scores]),
            agent=jnp.where(valid, agent, -1),
            action=jnp.where(valid, s.action[agent], -1),
            time=jnp.where(valid, now, jnp.inf),
            travel=s.travel,
            exposure=jnp.where(valid, self._exposure(beta, s.pos[agent]), 0.0),
        )

    def _failure_times(self, key, params: Params):
        """(J,) configured failure times (padded with inf), each capped by an
        exponential draw of rate fail_rate (rate 0: never)."""
        J = self.spec.J
        n = params.fail_times.shape[0]
        configured = jnp.full(J, jnp.inf, params.fail_times.dtype).at[:n].set(params.fail_times[:J])
        u = _per_agent_uniform(key, J)
        sampled = jnp.where(
            params.fail_rate > 0,
            -jnp.log1p(-u) / jnp.where(params.fail_rate > 0, params.fail_rate, 1.0),
            jnp.inf,
        )
        # The mission budget (model §13) ends every agent's work as a failure would.
        return jnp.minimum(jnp.minimum(configured, sampled), params.budget)

    def _first_key(self, s: State, agent):
        """Key of an agent's first decision (at its start event)."""
        return jax.random.fold_in(s.key[Stream.FIRST_DECISION], agent)

    # ---- trial ------------------------------------------------------------------
    def init(self, key, params: Params) -> State:
        """Signal, empty history, and every active agent due to start at time 0."""
        spec, M, J, T = self.spec, self.spec.M, self.spec.J, self.spec.T
        ftype = jnp.result_type(float)
        sums = self.model.empty(ftype)
        clip = self.clipc.init(M, ftype)
        # Every active agent takes its first task at a start event at time 0 (the first
        # steps of the scan), so the decision is compiled once, in the step.
        active = jnp.arange(J) < params.n_agents  # padded agent slots stay idle for good
        keys = streams(key)
        return State(
            key=keys,
            beta=self._signal(keys[Stream.SIGNAL], params),
            finish=jnp.where(active, 0.0, jnp.inf).astype(ftype),
            action=jnp.full(J, -1, jnp.int32),
            pos=jnp.full(J, spec.start_cell, jnp.int32),
            count=jnp.zeros(J, jnp.int32),
            travel=jnp.zeros(J, ftype),
            leg=jnp.zeros(J, ftype),
            fail=self._failure_times(keys[Stream.FAILURE], params).astype(ftype),
            done=jnp.int32(0),
            sums=sums,
            clip=clip,
            rx=self.seen.init(sums, J, M, ftype),
            log=self.keep.init(T, self.sensor.slots, J, ftype, clip),
            check=checks.initial(spec, self.visible, params, self.policy.predict is not None),
            clock=jnp.zeros((), ftype),
        )

    @staticmethod
    def _mask(m, a, cells, w, wy, wc, arr):
        """The readings of tasks that really complete (`m`, broadcast over slots and
        receivers); others weigh 0 and never arrive."""
        wc = jax.tree.map(lambda x: jnp.where(m, x, 0.0), wc)
        return a, cells, jnp.where(m, w, 0.0), jnp.where(m, wy, 0.0), wc, jnp.where(m, arr, jnp.inf)

    def _assign(self, s: State, go, at, now, a, dist, dur, keep):
        """Phase assign: agents `go` (J,) take actions a at `now`, finishing after dur;
        agents `at` that do not go finish for good where `keep` is false."""
        return s._replace(
            action=jnp.where(at & go, a, s.action),
            finish=jnp.where(
                at, jnp.where(go, now + dur, jnp.where(keep, s.finish, jnp.inf)), s.finish
            ),
            leg=jnp.where(at, jnp.where(go, dist, 0.0), s.leg),
            count=s.count + (at & go).astype(jnp.int32),
        )

    def commit(self, s: State, turn: Turn, a, dist, dur, bad) -> State:
        """Phase assign: the agents `turn.go` take actions a (J,) at `turn.now`, finishing
        after dur; agents `turn.at` that do not go stop for good where `turn.keep` is
        false; the trial's check keeps the first bad decision."""
        s = self._assign(s, turn.go, turn.at, turn.now, a, dist, dur, turn.keep)
        agents = jnp.arange(self.spec.J)
        return s._replace(check=checks.merge(s.check, bad, turn.go, s.done, agents, a))

    def advance(self, s: State, params: Params, n_rows=None):
        """Phases complete, deliver, record of the step's completions (`_take`: one event
        in async mode, one round in sync): the world moves to each (model §16), each is
        measured, delivered and recorded from the pooled data after it. Returns (state,
        records of it, the Turn of decisions it leaves, the pooled data's (stats, belief,
        clip) that agents seeing all data decide from)."""
        n_rows = self.spec.T if n_rows is None else n_rows
        J, each = self.spec.J, self._each
        key = jax.random.fold_in(s.key[Stream.EVENT], s.done)
        km, kd = jax.random.split(key)
        c, turn_of = self._take(s, params, km, kd)
        betas = self.world.moves(c.motion, s.beta, s.clock, c.time, c.live, params)
        done = each(lambda j, k, t, b: self._measure(k, s, j, t, params, b))(
            c.agent, c.key, c.time, betas
        )
        done = self._mask(c.live[:, None], *done)
        s, after = self._deliver(s, *done, c, params)
        hit = jnp.any((c.agent[:, None] == jnp.arange(J)) & c.live[:, None], axis=0)
        s = s._replace(
            beta=betas[-1],
            pos=jnp.where(hit, self._pos[s.action], s.pos),
            travel=s.travel + jnp.where(hit, s.leg, 0.0),
            done=s.done + jnp.sum(c.live, dtype=jnp.int32),
        )
        # record, from the pooled data after each completion
        sums, clips = after
        stats = each(lambda x, n: self._pooled(s, x, n_rows, n))(sums, c.n_done)
        posts = each(lambda x, cl: self.belief(x, params, cl))(stats, clips)
        rec = each(lambda x, cl, b, j, v, t, w: self._record(s, x, cl, b, j, t, params, v, w))(
            stats, clips, posts, c.agent, c.live, c.time, betas
        )
        pooled = jax.tree.map(lambda x: x[-1], (stats, posts, clips))  # all the step's data
        return s, jax.tree.map(self._out, rec), turn_of(s), pooled

    def pending(self, s: State):
        """bool (J,) the completion test: agents whose task will still complete (it
        ends before the agent fails) or that are due to start (a first task to take)."""
        return jnp.isfinite(s.finish) & ((s.finish <= s.fail) | (s.action < 0))

    def _take_async(self, s: State, params: Params, km, kd):
        """One event: the earliest finisher completes (ties: lowest index) and is the one
        to decide its next task (if tasks remain). Returns (Completions, state -> Turn).

        A task that would end after its agent's failure time never completes, and the
        agent stops for good; the other agents go on until T measurements are done.
        When every agent has failed, the remaining events are empty (see `_record`).
        The first events are the active agents' start events at time 0 (first decisions,
        no measurement), whose records `finish_records` drops."""
        T, J = self.spec.T, self.spec.J
        starts = jnp.isfinite(s.finish) & (s.action < 0)  # due to take a first task
        completes = self.pending(s)
        eff = jnp.where(completes, s.finish, jnp.inf)
        i = jnp.argmin(eff)
        start = starts[i]  # a start event: no measurement, only the first decision
        valid = completes[i] & ~start
        now = eff[i]
        kw = jax.random.fold_in(s.key[Stream.MOTION], s.done)
        c = Completions(
            agent=i[None], live=valid[None], time=now[None], key=km[None], motion=kw[None],
            row=jnp.where(valid, s.done, T)[None], n_done=None,
        )  # fmt: skip

        def turn(s: State) -> Turn:  # every active agent starts (T >= J), starts first
            k = jnp.where(start, self._first_key(s, i), kd)
            in_flight = jnp.sum(completes) - 1  # others' tasks that will still complete
            go = start | (valid & (s.done + in_flight < T) & (now < s.fail[i]))
            at = jnp.arange(J) == i
            return Turn(
                agent=i.astype(jnp.int32), now=now, key=jnp.broadcast_to(k, (J,) + k.shape),
                go=at & go, at=at, keep=jnp.broadcast_to(~valid, (J,)),
            )  # fmt: skip

        return c, turn

    def _take_sync(self, s: State, params: Params, km, kd):
        """One round: all running tasks complete (in finish order; a failed agent's is
        lost); the agents that still have tasks to start decide together at the round
        end, when everything not dropped has arrived (so received sums are exact)."""
        J, T = self.spec.J, self.spec.T
        first = jnp.all(s.action < 0)  # the start round: every agent takes its first task
        completes = self.pending(s) & ~first  # after it, every running agent has a task
        eff = jnp.where(completes, s.finish, jnp.inf)
        order = jnp.argsort(eff, stable=True)  # idle or failed agents last
        running = completes[order]
        n_run = jnp.sum(running, dtype=jnp.int32)
        R = jnp.where(
            first, 0.0, jnp.max(jnp.where(completes, s.finish, -jnp.inf)) + params.latency
        )
        kw = jax.random.fold_in(s.key[Stream.MOTION], s.done)
        n = jnp.arange(J)
        c = Completions(
            agent=order, live=running, time=s.finish[order],
            key=jax.vmap(lambda j: jax.random.fold_in(km, j))(order),
            motion=jax.vmap(lambda m: jax.random.fold_in(kw, m))(n),
            row=jnp.where(running, s.done + n, T), n_done=s.done + n + 1,
        )  # fmt: skip

        def turn(s: State) -> Turn:
            alive = (n < params.n_agents) & (first | ((s.fail > R) & (n_run > 0)))
            rank = jnp.cumsum(alive) - 1  # the first remaining tasks go to the lowest indices
            go = alive & (s.done + rank < T)
            keys = jax.vmap(
                lambda j: jnp.where(first, self._first_key(s, j), jax.random.fold_in(kd, j))
            )(n)
            return Turn(
                agent=jnp.argmax(go).astype(jnp.int32), now=R, key=keys, go=go,
                at=jnp.ones(J, bool), keep=jnp.zeros(J, bool),
            )  # fmt: skip

        return c, turn

    def row_buckets(self) -> tuple[int, ...]:
        """Sensors whose statistics are read from the history (`Hints.row_buckets`): the
        history lengths a step's posteriors may use, multiples of 16 * ceil(T / 128) up
        to T (at most 8 lengths, each a branch of the compiled step; a posterior of rows
        costs O(rows^2 M) per EM sweep, so a trial pays about 0.4 of what T rows at
        every step would cost)."""
        T = self.spec.T
        step = 16 * -(-T // 128)
        return (*range(step, T, step), T)

    def segments(self, start: int, stop: int) -> list[tuple[int, int, int]]:
        """Steps [start, stop) as (rows, first, end) runs of steps that use the same
        history length: step e reads at most e + 1 measurements in async mode, e * J in
        sync, and takes the first bucket (`row_buckets`) that holds them."""
        buckets, J, T = self.row_buckets(), self.spec.J, self.spec.T
        out: list = []
        for e in range(start, stop):
            need = min(T, e + 1 if self.spec.mode == "async" else e * J)
            b = next(x for x in buckets if x >= need)
            if out and out[-1][0] == b:
                out[-1][2] = e + 1
            else:
                out.append([b, e, e + 1])
        return [tuple(x) for x in out]

    def finish_records(self, rec: Record, n_agents) -> Record:
        """(n_steps[, J], ...) records of a trial's events (a scan's output, or the
        environment's `EnvState.records`) -> (T, ...) in completion order: the one
        placement of the records. n_agents: int () the trial's `Params.n_agents`.

        Async: the start events (one per active agent) come first and are dropped.
        Sync: the start round is dropped; rounds hold J slots each, idle ones (time inf)
        last; they are dropped."""
        T = self.spec.T
        if self.spec.mode == "sync":
            rec = jax.tree.map(lambda x: x[1:].reshape((-1,) + x.shape[2:]), rec)
            keep = jnp.argsort(~jnp.isfinite(rec.time), stable=True)[:T]
            return jax.tree.map(lambda x: x[keep], rec)
        n_start = jnp.minimum(self.spec.J, n_agents)
        return jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, n_start, T), rec)


def trial_keys(seed: int, trials: int, start: int = 0):
    """Trial i uses fold_in(PRNGKey(seed), i): adding trials never changes existing ones."""
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(start, start + trials))


def n_steps(spec: Spec) -> int:
    """Scan steps per trial: J start events and T events (async; with padded agents
    the steps past the last event are empty), or the start round and ceil(T / J_min)
    rounds (sync), J_min the fewest agents of any cell sharing the program (extra
    rounds do nothing)."""
    if spec.mode == "async":
        return spec.J + spec.T
    return 1 + -(-spec.T // (spec.J_min or spec.J))


class Start(Protocol):
    """start(key, params) -> Point: the trial of key (2,) before its first event."""

    def __call__(self, key: jax.Array, params: Params) -> Any: ...


class Step(Protocol):
    """step(p, params, n_rows=None) -> (p, Record): one step of the closed loop from the
    Point p (the pending decisions, then the next event; sync: a round, the Record
    (J,)-leading), reading n_rows history rows (None: T)."""

    def __call__(self, p: Any, params: Params, n_rows: int | None = None) -> tuple: ...


class Run(Protocol):
    """run(p, params, length, start=0) -> (p, Record (length, ...)): `length` steps of
    the closed loop from step `start` (the steps done before)."""

    def __call__(self, p: Any, params: Params, length: int, start: int = 0) -> tuple: ...


class Finish(Protocol):
    """finish(rec, params) -> Record (T, ...): the records (n_steps[, J], ...) of a
    trial's steps in completion order (`Simulator.finish_records`)."""

    def __call__(self, rec: Record, params: Params) -> Record: ...


class Rollout(Protocol):
    """rollout(key, params) -> (State, Record (T, ...)): a whole trial of key (2,), its
    final state and its records in completion order."""

    def __call__(self, key: jax.Array, params: Params) -> tuple[State, Record]: ...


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


class Point(NamedTuple):
    """A trial paused where its agents decide (the closed loop's carry, and the
    environment's): the loop's state, the decisions pending and the pooled data they
    may read."""

    loop: State  # the event loop's state (nats_jax.simulate.State)
    turn: Turn  # the decisions pending: the agents `turn.go` decide (none: all false)
    pooled: Any  # the pooled data's (stats, belief, clip) at the turn (agents that see all)

    @property
    def check(self):
        """int32 (4,) the trial's first bad decision (`State.check`)."""
        return self.loop.check

    @property
    def history(self):
        """The measurement history (`State.history`)."""
        return self.loop.history


class Observe(Protocol):
    """observe(p, params, n_rows=T, posterior=True) -> Observation: the view of the
    deciding agent(s) of the paused trial p (a Point or an EnvState), read on n_rows
    history rows; posterior=False leaves its mean and var None (the closed loop's
    decision, which reads only the view, key and belief)."""

    def __call__(
        self, p: Point, params: Params, n_rows: int = ..., posterior: bool = ...
    ) -> Observation: ...


class PolicyAction(Protocol):
    """policy_action(obs, params) -> int32 () (sync: (J,)): the spec's policy's
    decision(s) from `obs`, with its trial's keys."""

    def __call__(self, obs: Observation, params: Params) -> jax.Array: ...


class Transition(Protocol):
    """transition(p, action, params, n_rows=T) -> (Point, Record, dur (J,)): the pending
    decisions' actions applied (their verdict, commit) and the next event (sync: round)
    run; dur the applied tasks' durations (0 for agents not deciding)."""

    def __call__(
        self, p: Point, action: jax.Array, params: Params, n_rows: int = ...
    ) -> tuple[Point, Record, jax.Array]: ...


class Repool(Protocol):
    """repool(p, params, n_rows) -> Point: p with its pooled data read on n_rows history
    rows (`Hints.row_buckets`)."""

    def __call__(self, p: Point, params: Params, n_rows: int) -> Point: ...


class Core(NamedTuple):
    """The environment's step as the closed loop and `make_env` share it (`core`)."""

    start: Start  # the trial before its first event
    observe: Observe  # the view of the deciding agent(s)
    policy_action: PolicyAction  # the policy's action(s)
    transition: Transition  # the actions applied, the next event run
    no_action: jax.Array  # the action of a step where nobody decides (int32 () or (J,))
    repool: Repool  # the pooled data on another number of history rows


def core(sim: Simulator) -> Core:
    """The one step of the event loop, for the closed loop (`nats_jax.simulate.make`:
    `policy_action(observe(p))` then `transition`) and the environment (`make_env`).

    `transition(p, action, params)` applies the pending decisions' actions (async: one
    int32 (), the deciding agent's; sync: (J,), one per agent, entries of agents not
    deciding ignored) with their verdict (`checks.action_check`), commits them and runs the
    next event (sync: round), which sets the next pending decisions. Returns the Point,
    the event's Record and the applied tasks' durations (J,) (0 for agents not
    deciding). In sync mode observations carry a leading (J,) axis (every agent's view;
    those of agents not deciding are not used) and `policy_action` decides for each."""
    spec = sim.spec
    J, T = spec.J, spec.T
    sync = spec.mode == "sync"
    agents = jnp.arange(J)
    build = observation(spec, sim.sensor)
    # The observation's posterior is the pooled belief the loop has computed where the
    # agent sees the pooled data and the policy's belief is the sensor's posterior.
    reuse = sim.visible == "pooled" and sim.belief_is_posterior

    def observe_one(p: Point, j, params: Params, n_rows: int, posterior: bool):
        s, j = p.loop, jnp.asarray(j, jnp.int32)
        view, belief = sim.view(s, j, p.turn.now, p.pooled, n_rows)
        post = None
        if posterior:
            post = belief if reuse else sim.model.posterior(*view.stats, params)
        return build(view, post, params, s.done, key=p.turn.key[j], belief=belief)

    def deciding(f, turn: Turn):
        """f(agent) for the deciding agent (async) or every agent (sync), (J,)-leading."""
        if sync:
            return jax.vmap(f)(agents)
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (J,) + x.shape), f(turn.agent))

    def start(key, params: Params) -> Point:
        return _first_point(sim, sim.init(key, params), params)

    def observe(p: Point, params: Params, n_rows: int = T, posterior: bool = True):
        if sync:
            return jax.vmap(lambda j: observe_one(p, j, params, n_rows, posterior))(agents)
        return observe_one(p, p.turn.agent, params, n_rows, posterior)

    def policy_one(obs: Observation, params: Params):
        # Fenced (optimization_barrier): XLA fuses nothing across, so the decision
        # compiles to the same float32 bits in whatever program it runs (the closed
        # loop's scan, a learner's loop over `step_env`): unfenced, the fusion of its
        # inputs changes the last bits of a dense posterior, and NATS's argmax can flip.
        # Only what the policy reads passes the fence: the observation's posterior mean
        # and variance (a learner's) stay dead code in the closed loop.
        view = View(stats=obs.stats, pos=obs.pos, agent=obs.agent, count=obs.count, clip=obs.clip)
        view, key, belief, params = jax.lax.optimization_barrier(
            (view, obs.key, obs.belief, params)
        )
        a, _ = sim.choose(key, view, belief, params)
        return jax.lax.optimization_barrier(a)

    def policy_action(obs: Observation, params: Params):
        """The decision(s) the spec's policy takes from `obs` (with its trial's keys)."""
        if sync:
            return jax.vmap(lambda o: policy_one(o, params))(obs)
        return policy_one(obs, params)

    def transition(p: Point, action, params: Params, n_rows: int = T):
        s, turn = p.loop, p.turn
        a = jnp.broadcast_to(jnp.asarray(action, jnp.int32), (J,))

        def task(j):
            view, belief = sim.view(s, j, turn.now, p.pooled, n_rows)
            dist, dur = sim.task(turn.key[j], s, j, a[j], params)
            return dist, dur, checks.action_check(sim.policy, spec, a[j], view, params, belief)

        dist, dur, bad = deciding(task, turn)
        s = sim.commit(s, turn, a, dist, dur, bad)
        s, rec, turn_next, pooled = sim.advance(s, params, n_rows)
        return Point(s, turn_next, pooled), rec, jnp.where(turn.go, dur, 0.0)

    def repool(p: Point, params: Params, n_rows: int) -> Point:
        """The pooled data of `p` read on n_rows history rows (`Hints.row_buckets`: a
        new run of steps that read more rows carries them in the shape it uses)."""
        s = p.loop
        stats = sim._pooled(s, s.sums, n_rows)
        return p._replace(pooled=(stats, sim.belief(stats, params, s.clip), s.clip))

    no_action = jnp.zeros(J, jnp.int32) if sync else jnp.int32(0)
    return Core(start, observe, policy_action, transition, no_action, repool)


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
        if post is None:  # the closed loop's decision: no posterior of its own
            var = None
        else:
            var = post[1] if post[1].ndim == 1 else jnp.diagonal(post[1])
        return Observation(
            agent=jnp.asarray(view.agent, jnp.int32),
            pos=jnp.asarray(view.pos, jnp.int32),
            count=jnp.asarray(view.count, jnp.int32),
            t=jnp.asarray(t, jnp.int32),
            mean=None if post is None else model.mean(post),
            var=var,
            action_mask=sensor.valid_actions(view.agent, view.pos, params),
            stats=view.stats,
            clip=view.clip,
            key=key,
            belief=belief,
        )

    return build


def _first_point(sim: Simulator, s: State, params: Params) -> Point:
    """The Point of a trial's initial State before its first event: nobody decides."""
    J = sim.spec.J
    _, _, turn0, pooled0 = jax.eval_shape(lambda: sim.advance(s, params))
    zeros = lambda x: jnp.zeros(x.shape, x.dtype)  # noqa: E731
    none = Turn(
        agent=jnp.int32(0),
        now=jnp.zeros((), jnp.result_type(float)),
        key=jnp.zeros(turn0.key.shape, turn0.key.dtype),
        go=jnp.zeros(J, bool),
        at=jnp.zeros(J, bool),
        keep=jnp.ones(J, bool),
    )
    return Point(s, none, jax.tree.map(zeros, pooled0))


class Env(NamedTuple):
    """The pure functions of one trial of a spec (nothing jitted: jit and vmap them).

    The closed loop is the environment (`nats_jax.env`) plus the policy: `step` is
    `policy_action` of the pending decisions, then the environment's `transition`.
    A whole trial is `rollout(key, params)`, the same as `init`, `run` over `n_steps`
    steps and `finish`; the pieces are there to drive a trial step by step or in chunks.
    """

    spec: Spec
    policy: Policy
    n_steps: int  # scan steps of a whole trial (see `n_steps`)
    init: Start  # the trial before its first event
    step: Step  # one step: the pending decisions, then the next event (sync: round)
    run: Run  # `length` steps
    finish: Finish  # the steps' records in completion order
    rollout: Rollout  # a whole trial
    estimate: loop.ScoreEstimate  # the support the metrics score
    sensor: Sensor  # the sensor the trial runs (the policy's)


def make(
    spec: Spec,
    params: Params | None = None,
    *,
    visible: str | None = None,
    keep_history: bool = False,
    policy: Policy | None = None,
    grid: Grid | None = None,
    visibility=None,
) -> Env:
    """The trial functions of `spec` (like gymnax's and jumanji's `make`).

    visible: where deciding agents' data come from (static, see `visible_source`); by
    default the source `params` need, or without params the one that is right for any
    params ("history" in async mode, "received" in sync), which costs more per event.
    keep_history: keep the measurement history in the final state (replays).
    policy: a Policy to run instead of `spec.policy`'s (built on `grid`, `visibility`).
    Records come out in completion order, leading axis T (see `Record`).
    """
    if visible is None:
        visible = (
            visible_source(spec, params)
            if params is not None
            else "history"
            if spec.mode == "async"
            else "received"
        )
    sim = Simulator(spec, grid, visibility, policy, visible=visible, keep_history=keep_history)
    env = core(sim)
    steps = n_steps(spec)

    def own(p, params: Params):
        """Refuse a state this spec's init does not make (e.g. one of a spec with another
        T): its arrays would be read with this spec's shapes. Shapes are static, so the
        check runs once per trace and costs nothing in the program."""
        abstract = lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x))  # noqa: E731
        key = jax.ShapeDtypeStruct((2,), jnp.uint32)
        want = jax.eval_shape(env.start, key, jax.tree.map(abstract, params))
        ok = jax.tree.structure(p) == jax.tree.structure(want) and all(
            jnp.shape(a) == b.shape for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(want))
        )
        if not ok:
            raise schema.ConfigError(
                "state", "a State of another spec", f"a State made by this Env's init (T={spec.T})"
            )

    def against(p, params: Params):
        """p with the params it now runs with checked (`checks.against`): raises where
        they are concrete, flags the trial where traced."""
        predict = sim.policy.predict is not None
        check = checks.against(p.loop.check, spec, sim.visible, params, predict)
        return p._replace(loop=p.loop._replace(check=check))

    def decide(p, params: Params, n_rows):
        # the decision's inputs only: the observation's posterior is a learner's
        return env.policy_action(env.observe(p, params, n_rows, posterior=False), params)

    def step(p, params: Params, n_rows: int | None = None):
        own(p, params)
        n_rows = spec.T if n_rows is None else n_rows
        p, rec, _ = env.transition(against(p, params), decide(p, params, n_rows), params, n_rows)
        return p, rec

    def run(p, params: Params, length: int, start: int = 0):
        """`length` steps from step `start` (steps done before; a sensor that reads the
        history (`Hints.row_buckets`) reads only the rows that can be filled by then,
        one scan per row count)."""
        own(p, params)
        return _run(against(p, params), params, length, start)

    def scan(p, params: Params, lo: int, hi: int, n_rows: int):
        def body(p, _):
            # Step 0 (the trial before its first event) has no decision pending; its
            # decision is computed and ignored, so that every step is the one body: the
            # decision in a branch of its own (lax.cond) compiles to other float32 bits
            # than the environment's step (tests/test_env.py's equality).
            p, rec, _ = env.transition(p, decide(p, params, n_rows), params, n_rows)
            return p, rec

        return jax.lax.scan(body, p, None, length=hi - lo)

    def _run(p, params: Params, length: int, start: int = 0):
        if not sim.sensor.hints.row_buckets:
            return scan(p, params, start, start + length, spec.T)
        recs = []
        for rows, lo, hi in sim.segments(start, start + length):
            if jax.tree.leaves(p.pooled)[0].shape[0] != rows:  # the rows the steps read
                p = env.repool(p, params, rows)
            p, r = scan(p, params, lo, hi, rows)
            recs.append(r)
        return p, jax.tree.map(lambda *xs: jnp.concatenate(xs), *recs)

    def rollout(key, params: Params):
        p, rec = _run(env.start(key, params), params, steps)
        return p.loop, sim.finish_records(rec, params.n_agents)

    return Env(
        spec=spec,
        policy=sim.policy,
        n_steps=steps,
        init=env.start,
        step=step,
        run=run,
        finish=lambda rec, params: sim.finish_records(rec, params.n_agents),
        rollout=rollout,
        estimate=sim.estimate,
        sensor=sim.sensor,
    )
