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
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nats_jax import checks, llr, motion, schema
from nats_jax.policies import build
from nats_jax.sensing import History, Sensor, scatter
from nats_jax.types import Params, Policy, Spec, View
from nats_jax.world import Grid, make_grid, noise_one_sided, sample_signal, sample_weighted


class State(NamedTuple):
    """Per-trial carry. J agents, T measurements, Q slots per reading (the sensor's),
    M cells. `sums` are the sensor's running statistics (`BeliefModel.empty`: e.g.
    `CellStats` (M,) each; () for a sensor that gathers its statistics from the history).

    The per-agent received sums exist only where decisions read them (Simulator
    `visible="received"`), the history only where it is kept (`visible="history"`,
    `keep_history`, or a sensor without running sums), the clip evidence only for the
    llr estimate (`spec.estimate`) or a belief that reads it (`Policy.clip`, e.g.
    nats_exact; per agent `rx_clip` where decisions read received sums); otherwise those
    fields have a leading axis of length 0.
    """

    key: jax.Array  # trial key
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
    clip: jax.Array  # (M,) pooled clip evidence of one-sided readings (llr.clip_evidence)
    rx: Any  # (J, ...) the `sums` each agent has received, delivery taken as
    #          instantaneous: exact whenever latency is 0, and in sync mode
    rx_clip: jax.Array  # (J, M) the clip evidence each agent has received (as rx)
    measured: jax.Array  # int32 (T,) history: the action of measurement t (0: none yet)
    w: jax.Array  # (T, Q) history: 1/s per slot (0 for invalid)
    wy: jax.Array  # (T, Q) history: y/s per slot
    arrival: jax.Array  # (T, J) time measurement t reaches agent i (inf: not yet / never)
    wc: jax.Array  # (T, Q) history: clip evidence per slot (llr estimate, clip belief)
    check: jax.Array  # int32 (4,) the trial's first bad decision (checks.FIELDS); 0: none
    clock: Any = 0.0  # () time the world and the running sums were last moved to
    #                   (model §16: motion and forgetting between events)

    @property
    def history(self) -> History:
        """The measurement history (`nats_jax.sensing.History`)."""
        return History(self.measured, self.w, self.wy)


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


def _hypot(dx, dy):
    return jnp.sqrt(dx * dx + dy * dy)  # elementwise: the same bits in any batch


class Simulator:
    """Builds the pure per-trial functions for one static spec, sensor and policy.

    The sensor (`nats_jax.sensing`) is the policy's (`Policy.sensor`): the loop asks it
    for readings, statistics and hints and never for its name.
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
        self.llr = spec.estimate == "llr"
        self.both = spec.estimate is None  # a program for both estimates (batch.plan):
        #                                    each cell's traced params.llr picks one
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
        self.keep_clip = self.llr or self.both or self.clip_belief
        if visible == "received" and not self.model.running:
            visible = "history"  # no running sums to keep per agent: the same data
        self.visible = visible
        self.keep_history = keep_history or visible == "history" or not self.model.running
        self._moving(spec)
        tab = self.sensor.table
        self._pos = jnp.asarray(tab.pos)
        self._xy = jnp.asarray(self.grid.xy)
        # model §13's visibility fraction v (exposure; stealthy targets), None: open ground
        frac = None
        if spec.terrain is not None:
            from nats_jax.terrain import fraction_for_spec

            frac = fraction_for_spec(spec.terrain)
        self._frac = None if frac is None else jnp.asarray(frac)
        self._target_w = None
        if spec.targets == "stealthy":
            from nats_jax.world import stealthy_weights

            self._target_w = jnp.asarray(stealthy_weights(frac))

    def _moving(self, spec: Spec):
        """model §16's static choices: the world's walk, forgetting, the policy's
        prediction; each needs running sums to move (region sensing refits its dense
        belief from the history, which it cannot age cheaply)."""
        self.walk = spec.motion == "walk"
        if spec.motion not in motion.MOTIONS:
            raise schema.ConfigError("world.motion", spec.motion, ", ".join(motion.MOTIONS))
        self.forget = spec.forget
        self.predict = self.policy.predict
        self.aging = self.forget is not None or self.predict is not None
        if (self.walk or self.aging) and not self.model.running:
            key, value = ("world.motion", "walk") if self.walk else ("sbl.forget", spec.forget)
            raise schema.ConfigError(
                key, value, f"a sensor with running sums (not sensing={spec.sensing}; model §16)"
            )

    def _move(self, key, beta, t0, t1, live, params: Params):
        """The signal after the targets' walk from t0 to t1 (model §16; `live` false or
        a static world: beta unchanged)."""
        if not self.walk:
            return beta
        mean = params.move_rate * jnp.where(live, t1 - t0, 0.0)
        n1, n2 = self.spec.n1, self.spec.n2
        occ = motion.walk(key, beta > 0, n1, n2, mean.astype(beta.dtype), self.spec.max_steps)
        return jnp.where(occ, jnp.max(beta), 0.0).astype(beta.dtype)

    def _age(self, sums, clip, rx, rx_clip, dt, params: Params):
        """The running sums (pooled and received) dt later: model §16's forgetting,
        every reading's weight times exp(-dt / tau), then the policy's prediction."""
        if self.forget is not None:
            f = jnp.exp(-dt / self.forget)
            scale = lambda x: x * f.astype(x.dtype)  # noqa: E731
            sums, clip = jax.tree.map(scale, sums), scale(clip)
            rx, rx_clip = jax.tree.map(scale, rx), scale(rx_clip)
        if self.predict is not None:
            c = clip if self.clip_belief else None
            sums, c = self.predict(sums, c, dt, params)
            if self.visible == "received":
                rc = rx_clip if self.clip_belief else None
                rx, _ = jax.vmap(lambda x, y: self.predict(x, y, dt, params))(rx, rc)
        return sums, clip, rx, rx_clip

    # ---- phases -----------------------------------------------------------------
    def _measure(self, key, s: State, agent, now, params: Params, beta=None):
        """Completes `agent`'s task at `now`: its action, per slot the statistics' key
        (`Sensor.measure`), weights w = 1/s and w y, the clip evidence (llr estimate;
        else None), and arrival times. beta: the world read (None: the state's)."""
        ko, kp = jax.random.split(key)
        beta = s.beta if beta is None else beta
        a = jnp.maximum(s.action[agent], 0)  # -1 (no task yet): masked by the caller
        var = self.policy.belief_var(params)
        cells, w, y = self.sensor.reading(ko, beta, a, params, agent, s.pos[agent], var)
        keep = self.keep_clip
        one_sided = noise_one_sided(self.spec.one_sided, params)
        wc = llr.clip_evidence(y, w, params.mu_s, one_sided) if keep else None
        J = self.spec.J
        dropped = _per_agent_uniform(kp, J) < params.p_drop
        arr = jnp.where(dropped, jnp.inf, now + params.latency)
        arr = jnp.where(jnp.arange(J) == agent, now, arr)
        return a, cells, w, w * y, wc, arr

    def _deliver(
        self, s: State, acts, cells, w, wy, wc, arr, rows, times=None, live=None, params=None
    ):
        """Adds completed measurements (leading axis n, in order) to the pooled sums and,
        where kept, to every receiver that is not dropped (arrival < inf), and writes
        them to history rows `rows` (row T and beyond: dropped). Elementwise adds in
        measurement order. times, live (n,): completion times and which complete, the
        clock moved to them and, with model §16's aging, the sums aged before each
        (None: neither; params: the traced numbers aging reads). Returns (state,
        [(pooled sums, clip) after each])."""
        sums, clip, rx, rx_clip = s.sums, s.clip, s.rx, s.rx_clip
        after = []
        clock = s.clock
        for n in range(cells.shape[0]):
            if times is not None:
                if self.aging:
                    dt = jnp.where(live[n], times[n] - clock, 0.0)
                    sums, clip, rx, rx_clip = self._age(sums, clip, rx, rx_clip, dt, params)
                clock = jnp.where(live[n], times[n], clock)
            d = self.model.add(cells[n], w[n], wy[n])
            sums = jax.tree.map(jnp.add, sums, d)
            if self.keep_clip:
                dc = scatter(self.spec.M, cells[n], wc[n])
                clip = clip + dc
            after.append((sums, clip))
            if self.visible == "received":
                got = jnp.isfinite(arr[n])[:, None]
                rx = jax.tree.map(lambda r, x, g=got: r + g.astype(x.dtype) * x, rx, d)
                if self.clip_belief:
                    rx_clip = rx_clip + got.astype(dc.dtype) * dc
        s = s._replace(sums=sums, clip=clip, rx=rx, rx_clip=rx_clip)
        if times is not None:
            s = s._replace(clock=clock.astype(s.clock.dtype))
        if self.keep_history:
            s = s._replace(
                measured=s.measured.at[rows].set(acts, mode="drop"),
                w=s.w.at[rows].set(w, mode="drop"),
                wy=s.wy.at[rows].set(wy, mode="drop"),
                arrival=s.arrival.at[rows].set(arr, mode="drop"),
                wc=s.wc.at[rows].set(wc, mode="drop") if self.keep_clip else s.wc,
            )
        return s, after

    def _pooled(self, s: State, sums, n_rows, n_done=None):
        """Statistics of the first n_done measurements (None: all completed), all agents
        (`BeliefModel.pooled`)."""
        return self.model.pooled(sums, s.history, n_rows, n_done)

    def _visible(self, s: State, agent, now, pooled, n_rows):
        """(stats, belief or None, clip or None) of the measurements that reached `agent`
        by `now`; `pooled` is the pooled data's (stats, belief, clip), what every agent
        sees with visible="pooled". clip: the (M,) clip evidence, for a belief that reads
        it (else None)."""
        if self.visible == "pooled":
            stats, post, clip = pooled
            return stats, post, clip if self.clip_belief else None
        seen = s.arrival[:, agent] <= now
        if self.visible == "received":
            clip = s.rx_clip[agent] if self.clip_belief else None
            return jax.tree.map(lambda x: x[agent], s.rx), None, clip
        hist, wc = s.history, s.wc
        if self.forget is not None:  # model §16: a row weighs exp(-age / tau)
            t = jnp.where(seen, jnp.min(s.arrival, axis=1), now)  # completion times
            f = jnp.where(seen, jnp.exp(-(now - t) / self.forget), 0.0)[:, None]
            hist, wc = History(s.measured, s.w * f, s.wy * f), wc * f[: wc.shape[0]]
        clip = None
        if self.clip_belief:  # one-hot cells: the slots' cells from the action table
            cells = jnp.asarray(self.sensor.table.cells)[s.measured]
            clip = scatter(self.spec.M, cells, jnp.where(seen[:, None], wc, 0.0))
        return self.model.gather(hist, seen, n_rows), None, clip

    def view(self, s: State, agent, now, pooled, n_rows):
        """(View, belief or None) of `agent` at `now`: what its decision reads (see
        `_visible`); the belief is the pooled posterior where the agent sees all data."""
        stats, belief, clip = self._visible(s, agent, now, pooled, n_rows)
        view = View(stats=stats, pos=s.pos[agent], agent=agent, count=s.count[agent], clip=clip)
        return view, belief

    def choose(self, key, view: View, belief, params: Params):
        """Phase decide: the policy's action from `view` with the decision key `key`
        (its first half; the second times the task, `task`) and checks.decide's verdict."""
        kd, _ = jax.random.split(key)
        return checks.decide(self.policy, self.spec, kd, view, params, belief)

    def task(self, key, s: State, agent, a, params: Params):
        """(metres to action a's position, the task's duration) for `agent`, timed by
        the second half of its decision key."""
        _, kt = jax.random.split(key)
        here, there = self._xy[s.pos[agent]], self._xy[self._pos[a]]
        dist = _hypot(there[0] - here[0], there[1] - here[1])
        u = jax.random.uniform(kt, (), minval=-1.0, maxval=1.0)
        inv = self.sensor.time_per_metre(agent, params)
        dur = params.sense_time * (1.0 + params.jitter * u) + dist * inv
        return dist, dur

    def valid_actions(self, s: State, agent, params: Params):
        """bool (A,): the actions `agent` may take from where it stands (the sensor's,
        `Sensor.valid_actions`: a team's depend on its kind and position, model §13)."""
        return self.sensor.valid_actions(agent, s.pos[agent], params)

    def belief(self, stats, params: Params, clip=None):
        """The policy's posterior of statistics `stats` (and the clip evidence, for a
        belief that reads it)."""
        if self.clip_belief:
            return self.policy.belief(*stats, params, clip)
        return self.policy.belief(*stats, params)

    def estimate(self, stats, clip, params: Params, belief=None):
        """bool (M,): the support the metrics score, of pooled statistics: the policy's
        estimate (model §8), or with `spec.estimate == "llr"` `llr.estimate` (per-cell
        statistics only)."""
        if self.llr:
            return llr.estimate(stats.prec, stats.hy, clip, params)
        if belief is None and self.clip_belief:
            belief = self.belief(stats, params, clip)
        est = self.policy.estimate(*stats, params, belief)
        if self.both:  # both computed, the cell's selected: the arrays of either program
            est = jnp.where(params.llr, llr.estimate(stats.prec, stats.hy, clip, params), est)
        return est

    def _record(
        self, s: State, stats, clip, belief, agent, now, params: Params, valid=True, beta=None
    ):
        """Metrics of the pooled data after a completion against the world `beta` then
        (None: the state's); an event with no completion (every agent has failed)
        repeats them with agent -1 and time inf."""
        beta = s.beta if beta is None else beta
        # Both estimates scored where the spec leaves it to the cells, stacked (2,):
        # [policy, llr] (runner.run_cells keeps each cell's; a pair shares one simulation)
        both = (0, 1) if self.both else (None,)
        ests = [
            self.estimate(stats, clip, params if x is None else params._replace(llr=x), belief)
            for x in both
        ]
        scores = [(est == (beta > 0), est & (beta > 0)) for est in ests]
        pick = (lambda x: x[0]) if len(ests) == 1 else jnp.stack
        packed = {}
        if self.walk:  # model §16: the supports, for the host's OSPA and the tracks
            packed = dict(truth=jnp.packbits(beta > 0), est=pick([jnp.packbits(e) for e in ests]))
        return Record(
            **packed,
            full=pick([jnp.all(right) for right, _ in scores]),
            partial=pick([jnp.mean(right.astype(beta.dtype)) for right, _ in scores]),
            found=pick([jnp.sum(hit, dtype=jnp.int32) for _, hit in scores]),
            agent=jnp.where(valid, agent, -1),
            action=jnp.where(valid, s.action[agent], -1),
            time=jnp.where(valid, now, jnp.inf),
            travel=s.travel,
            exposure=jnp.where(valid, self._exposure(beta, s.pos[agent]), 0.0),
        )

    def _exposure(self, beta, pos):
        """model §13's exposure of standing at `pos`: sum_c [beta_c > 0] v(c, pos)
        (open ground: v = 1, the number of targets)."""
        on = (beta > 0).astype(beta.dtype)
        if self._frac is None:
            return jnp.sum(on)
        return jnp.sum(on * self._frac[:, pos].astype(beta.dtype))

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
        return jax.random.fold_in(stream(s.key, Stream.FIRST_DECISION), agent)

    # ---- trial ------------------------------------------------------------------
    def init(self, key, params: Params) -> State:
        """Signal, empty history, and every active agent due to start at time 0."""
        spec, M, J, T = self.spec, self.spec.M, self.spec.J, self.spec.T
        Qn = self.sensor.slots
        ftype = jnp.result_type(float)
        if self._target_w is None:
            beta = sample_signal(stream(key, Stream.SIGNAL), M, params.k, params.mu_s)
        else:  # stealthy targets (model §13)
            beta = sample_weighted(
                stream(key, Stream.SIGNAL), self._target_w, params.k, params.mu_s
            )
        sums = self.model.empty(ftype)
        Jr = J if self.visible == "received" else 0
        Th = T if self.keep_history else 0
        Mc, Tc = (M, Th) if self.keep_clip else (0, 0)
        Jc = Jr if self.clip_belief else 0
        # Every active agent takes its first task at a start event at time 0 (the first
        # steps of the scan), so the decision is compiled once, in the step.
        active = jnp.arange(J) < params.n_agents  # padded agent slots stay idle for good
        return State(
            key=key,
            beta=beta,
            finish=jnp.where(active, 0.0, jnp.inf).astype(ftype),
            action=jnp.full(J, -1, jnp.int32),
            pos=jnp.full(J, spec.start_cell, jnp.int32),
            count=jnp.zeros(J, jnp.int32),
            travel=jnp.zeros(J, ftype),
            leg=jnp.zeros(J, ftype),
            fail=self._failure_times(stream(key, Stream.FAILURE), params).astype(ftype),
            done=jnp.int32(0),
            sums=sums,
            clip=jnp.zeros(Mc, ftype),
            rx=jax.tree.map(lambda x: jnp.zeros((Jr,) + x.shape, x.dtype), sums),
            rx_clip=jnp.zeros((Jc, M if Jc else 0), ftype),
            measured=jnp.zeros(Th, jnp.int32),
            w=jnp.zeros((Th, Qn), ftype),
            wy=jnp.zeros((Th, Qn), ftype),
            arrival=jnp.full((Th, J), jnp.inf, ftype),
            wc=jnp.zeros((Tc, Qn), ftype),
            check=checks.initial(spec, self.visible, params),
            clock=jnp.zeros((), ftype),
        )

    @staticmethod
    def _mask(m, a, cells, w, wy, wc, arr):
        """The readings of tasks that really complete (`m`, broadcast over slots and
        receivers); others weigh 0 and never arrive."""
        wc = None if wc is None else jnp.where(m, wc, 0.0)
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
        """Phases complete, deliver, record: one event (async) or one round (sync).
        Returns (state, records of it, the Turn of decisions it leaves, the pooled data's
        (stats, belief, clip) that agents seeing all data decide from)."""
        n_rows = self.spec.T if n_rows is None else n_rows
        if self.spec.mode == "async":
            return self._advance_async(s, params, n_rows)
        return self._advance_sync(s, params, n_rows)

    def step(self, s: State, params: Params, n_rows: int | None = None):
        """One scan step of the closed loop: advance, then every agent of the turn decides
        (`choose`, `task`) and the decisions are committed. n_rows: history rows a sensor
        that reads the history reads (all T by default; `segments` gives the fewest that
        hold every measurement by then)."""
        n_rows = self.spec.T if n_rows is None else n_rows
        s, rec, turn, pooled = self.advance(s, params, n_rows)
        J = self.spec.J

        def decide(key, j):
            view, belief = self.view(s, j, turn.now, pooled, n_rows)
            a, bad = self.choose(key, view, belief, params)
            return (a, *self.task(key, s, j, a, params), bad)

        if self.spec.mode == "async":  # one agent decides: the turn's first
            i = turn.agent
            a, dist, dur, bad = (jnp.broadcast_to(x, (J,)) for x in decide(turn.key[i], i))
        else:  # a round: every agent decides from the round's data
            a, dist, dur, bad = jax.vmap(decide)(turn.key, jnp.arange(J))
        return self.commit(s, turn, a, dist, dur, bad), rec

    def _advance_async(self, s: State, params: Params, n_rows):
        """One event: the earliest finisher completes and the metrics are recorded; it is
        the one to decide its next task (if tasks remain).

        A task that would end after its agent's failure time never completes, and the
        agent stops for good; the other agents go on until T measurements are done.
        When every agent has failed, the remaining events are empty (see `_record`).
        The first events are the active agents' start events at time 0 (first decisions,
        no measurement), whose records `finish_records` drops.
        Per-agent updates are masked elementwise writes over the J slots (a dynamic
        index write would become a scatter under vmap)."""
        T, J = self.spec.T, self.spec.J
        key = jax.random.fold_in(stream(s.key, Stream.EVENT), s.done)
        km, kd = jax.random.split(key)
        starts = jnp.isfinite(s.finish) & (s.action < 0)  # due to take a first task
        completes = starts | (jnp.isfinite(s.finish) & (s.finish <= s.fail))
        eff = jnp.where(completes, s.finish, jnp.inf)
        i = jnp.argmin(eff)  # ties: lowest index
        start = starts[i]  # a start event: no measurement, only the first decision
        valid = completes[i] & ~start
        now = eff[i]
        me = (jnp.arange(J) == i) & valid
        # the world moves to now (model §16), then complete, deliver
        if self.walk:
            kw = jax.random.fold_in(stream(s.key, Stream.MOTION), s.done)
            s = s._replace(beta=self._move(kw, s.beta, s.clock, now, valid, params))
        done = self._mask(valid, *self._measure(km, s, i, now, params))
        done = jax.tree.map(lambda x: x[None], done)
        e = jnp.where(valid, s.done, T)  # row T: write dropped
        s, _ = self._deliver(s, *done, e[None], now[None], valid[None], params)
        s = s._replace(
            pos=jnp.where(me, self._pos[s.action[i]], s.pos),
            travel=s.travel + jnp.where(me, s.leg, 0.0),
            done=s.done + valid.astype(jnp.int32),
        )
        # record
        stats = self._pooled(s, s.sums, n_rows)  # all completed measurements
        post = self.belief(stats, params, s.clip)
        rec = self._record(s, stats, s.clip, post, i, now, params, valid)
        # the turn: every active agent starts (T >= J); the start events all come first.
        kd = jnp.where(start, self._first_key(s, i), kd)
        in_flight = jnp.sum(completes) - 1  # others' tasks that will still complete
        go = start | (valid & (s.done + in_flight < T) & (now < s.fail[i]))
        at = jnp.arange(J) == i
        turn = Turn(
            agent=i.astype(jnp.int32),
            now=now,
            key=jnp.broadcast_to(kd, (J,) + kd.shape),
            go=at & go,
            at=at,
            keep=jnp.broadcast_to(~valid, (J,)),
        )
        return s, rec, turn, (stats, post, s.clip)

    def _advance_sync(self, s: State, params: Params, n_rows):
        """One round: all running tasks complete (recorded in finish order); the agents
        that still have tasks to start decide together at the round end."""
        J, T = self.spec.J, self.spec.T
        done0 = s.done
        key = jax.random.fold_in(stream(s.key, Stream.EVENT), s.done)
        km, kd = jax.random.split(key)
        first = jnp.all(s.action < 0)  # the start round: every agent takes its first task
        completes = jnp.isfinite(s.finish) & (s.finish <= s.fail) & ~first  # failed: lost
        eff = jnp.where(completes, s.finish, jnp.inf)
        order = jnp.argsort(eff, stable=True)  # idle or failed agents last
        running = completes[order]
        n_run = jnp.sum(running, dtype=jnp.int32)
        R = jnp.where(
            first, 0.0, jnp.max(jnp.where(completes, s.finish, -jnp.inf)) + params.latency
        )
        # complete, deliver (pooled statistics after each completion, for the metrics)
        betas = self._walk_round(s, order, running, params)
        done = jax.vmap(
            lambda j, b: self._measure(jax.random.fold_in(km, j), s, j, s.finish[j], params, b)
        )(order, betas)
        done = self._mask(running[:, None], *done)
        rows = jnp.where(running, s.done + jnp.arange(J), T)  # T: dropped write
        times = s.finish[order]
        s, after = self._deliver(s, *done, rows, times, running, params)
        if betas is not None:
            s = s._replace(beta=betas[-1])
        new_pos = jnp.where(running, self._pos[s.action[order]], s.pos[order])
        s = s._replace(
            pos=s.pos.at[order].set(new_pos),
            travel=s.travel + jnp.where(completes, s.leg, 0.0),
            done=s.done + n_run,
        )
        # record
        sums, clips = (jax.tree.map(lambda *x: jnp.stack(x), *z) for z in zip(*after))
        stats = jax.vmap(lambda x, n: self._pooled(s, x, n_rows, n))(
            sums, done0 + jnp.arange(1, J + 1)
        )
        posts = jax.vmap(lambda x, c: self.belief(x, params, c))(stats, clips)
        rec = jax.vmap(
            lambda x, c, b, j, v, w: self._record(s, x, c, b, j, s.finish[j], params, v, w)
        )(stats, clips, posts, order, running, betas)
        # the turn: everything not dropped has arrived by the round end, so the received
        # sums are exact.
        agents = jnp.arange(J)
        alive = (agents < params.n_agents) & (first | ((s.fail > R) & (n_run > 0)))
        rank = jnp.cumsum(alive) - 1  # the first remaining tasks go to the lowest indices
        go = alive & (s.done + rank < T)
        keys = jax.vmap(
            lambda j: jnp.where(first, self._first_key(s, j), jax.random.fold_in(kd, j))
        )(agents)
        pooled = jax.tree.map(lambda x: x[-1], (stats, posts, clips))  # all the round's data
        turn = Turn(
            agent=jnp.argmax(go).astype(jnp.int32),
            now=R,
            key=keys,
            go=go,
            at=jnp.ones(J, bool),
            keep=jnp.zeros(J, bool),
        )
        return s, rec, turn, pooled

    def _walk_round(self, s: State, order, running, params: Params):
        """(J, M) the world at each completion of a sync round, in finish order (model
        §16); None in a static world."""
        if not self.walk:
            return None
        key = jax.random.fold_in(stream(s.key, Stream.MOTION), s.done)
        beta, t, out = s.beta, s.clock, []
        for n in range(self.spec.J):
            tn = s.finish[order[n]]
            beta = self._move(jax.random.fold_in(key, n), beta, t, tn, running[n], params)
            t = jnp.where(running[n], tn, t)
            out.append(beta)
        return jnp.stack(out)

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

    def finish_records(self, rec: Record, params: Params) -> Record:
        """(n_steps[, J], ...) per-trial scan output -> (T, ...) in completion order.

        Async: the start events (one per active agent) come first and are dropped.
        Sync: the start round is dropped; rounds hold J slots each, idle ones (time inf)
        last; they are dropped."""
        T = self.spec.T
        if self.spec.mode == "sync":
            rec = jax.tree.map(lambda x: x[1:].reshape((-1,) + x.shape[2:]), rec)
            keep = jnp.argsort(~jnp.isfinite(rec.time), stable=True)[:T]
            return jax.tree.map(lambda x: x[keep], rec)
        n_start = jnp.minimum(self.spec.J, params.n_agents)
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


class Env(NamedTuple):
    """The pure functions of one trial of a spec (nothing jitted: jit and vmap them).

    A whole trial is `rollout(key, params)`, the same as `init`, `run` over `n_steps`
    steps and `finish`; the pieces are there to drive a trial step by step or in chunks.
    """

    spec: Spec
    policy: Policy
    n_steps: int  # scan steps of a whole trial (see `n_steps`)
    init: Callable  # (key, params) -> State
    step: Callable  # (State, params) -> (State, Record of this step; (J,)-leading in sync)
    run: Callable  # (State, params, length: int, start=0) -> (State, Record (length, ...))
    finish: Callable  # (Record (n_steps, ...), params) -> Record (T, ...), completion order
    rollout: Callable  # (key, params) -> (final State, Record (T, ...))
    estimate: Callable  # (stats, clip, params) -> bool (M,): the support the metrics score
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
    steps = n_steps(spec)

    def own(s: State, params: Params):
        """Refuse a State this spec's init does not make (e.g. one of a spec with another
        T): its arrays would be read with this spec's shapes. Shapes are static, so the
        check runs once per trace and costs nothing in the program."""
        abstract = lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x))  # noqa: E731
        key = jax.ShapeDtypeStruct((2,), jnp.uint32)
        want = jax.eval_shape(sim.init, key, jax.tree.map(abstract, params))
        ok = jax.tree.structure(s) == jax.tree.structure(want) and all(
            jnp.shape(a) == b.shape for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(want))
        )
        if not ok:
            raise schema.ConfigError(
                "state", "a State of another spec", f"a State made by this Env's init (T={spec.T})"
            )

    def step(s: State, params: Params, n_rows: int | None = None):
        own(s, params)
        return sim.step(s, params, n_rows)

    def run(s: State, params: Params, length: int, start: int = 0):
        """`length` steps from step `start` (steps done before; a sensor that reads the
        history (`Hints.row_buckets`) reads only the rows that can be filled by then,
        one scan per row count)."""
        own(s, params)
        return _run(s, params, length, start)

    def _run(s: State, params: Params, length: int, start: int = 0):
        if not sim.sensor.hints.row_buckets:
            return jax.lax.scan(lambda c, _: sim.step(c, params), s, None, length=length)
        recs = []
        for rows, lo, hi in sim.segments(start, start + length):
            step = functools.partial(sim.step, params=params, n_rows=rows)
            s, r = jax.lax.scan(lambda c, _, f=step: f(c), s, None, length=hi - lo)
            recs.append(r)
        return s, jax.tree.map(lambda *xs: jnp.concatenate(xs), *recs)

    def rollout(key, params: Params):
        s, rec = _run(sim.init(key, params), params, steps)
        return s, sim.finish_records(rec, params)

    return Env(
        spec=spec,
        policy=sim.policy,
        n_steps=steps,
        init=sim.init,
        step=step,
        run=run,
        finish=sim.finish_records,
        rollout=rollout,
        estimate=sim.estimate,
        sensor=sim.sensor,
    )
