"""Asynchronous multi-agent event loop with masked updates (DESIGN 6) and metrics (DESIGN 8).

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
a sync round by agent index), from the pooled data of all agents: DESIGN 8, or with
`spec.estimate == "llr"` the likelihood-ratio estimate of `nats_jax.llr` (it changes
what is scored, never a decision).
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from nats_jax import llr
from nats_jax.policies import make_policy
from nats_jax.types import Params, Policy, Spec, View
from nats_jax.world import Grid, make_grid, observe, sample_signal


class State(NamedTuple):
    """Per-trial carry. J agents, T measurements, Q slots, M cells.

    The per-agent received sums exist only where decisions read them (Simulator
    `visible="received"`), the history only where it is kept (`visible="history"` or
    `keep_history`), the clip evidence only for the llr estimate (`spec.estimate`) or a
    belief that reads it (`belief.uses_clip`); otherwise those fields have a leading axis
    of length 0.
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
    prec: jax.Array  # (M,) pooled sufficient statistics of all completed measurements
    hy: jax.Array  # (M,)
    clip: jax.Array  # (M,) pooled clip evidence of one-sided readings (llr.clip_evidence)
    rx_prec: jax.Array  # (J, M) statistics each agent has received, delivery taken as
    rx_hy: jax.Array  # (J, M)   instantaneous: exact whenever latency is 0, and in sync mode
    rx_clip: jax.Array  # (J, M) received clip evidence (a belief that reads it, "received")
    cells: jax.Array  # int32 (T, Q) history: sensed cell per slot (M for invalid)
    w: jax.Array  # (T, Q) history: 1/s per slot (0 for invalid)
    wy: jax.Array  # (T, Q) history: y/s per slot
    arrival: jax.Array  # (T, J) time measurement t reaches agent i (inf: not yet / never)
    wc: jax.Array  # (T, Q) history: clip evidence per slot (llr estimate only)


class Record(NamedTuple):
    """Per-measurement outputs, in completion order (leading axis T)."""

    full: jax.Array  # bool: estimated support equals the true support
    partial: jax.Array  # float: fraction of cells right
    found: jax.Array  # int32: true targets inside the estimated support
    agent: jax.Array  # int32: who completed it
    action: jax.Array  # int32: its action index
    time: jax.Array  # float: completion time
    travel: jax.Array  # (J,) metres travelled per agent so far


class Stream(enum.IntEnum):
    """Named streams of a trial key, `fold_in(trial_key, stream)`: each random choice
    of a trial draws from its own stream, so no two share a key. The numbers are part of
    the results (changing one changes every trial), keep them."""

    SIGNAL = 0  # where the targets are
    FIRST_DECISION = 1  # each agent's first decision: fold_in(stream, agent)
    EVENT = 2  # event e: fold_in(stream, measurements done), split into measure, decide
    FAILURE = 3  # exponential failure times: per-agent uniforms


def stream(key, name: Stream):
    """The key of stream `name` of a trial key."""
    return jax.random.fold_in(key, int(name))


def _per_agent_uniform(key, J):
    """U(0, 1) per agent j from fold_in(key, j): agent j's draw does not depend on J, so
    padding the agent axis leaves every real agent's randomness unchanged."""
    return jax.vmap(lambda j: jax.random.uniform(jax.random.fold_in(key, j)))(jnp.arange(J))


def scatter(M, cells, vals):
    """Sum vals into M cells; index M (invalid slot) is dropped. The cells of one view
    are distinct, so for one view no two values meet and the result is exact."""
    return jnp.zeros(M + 1, vals.dtype).at[cells.reshape(-1)].add(vals.reshape(-1))[:M]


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
    """Builds the pure per-trial functions for one static spec and policy.

    visible: one of VISIBLE (see `visible_source`); keep_history: keep the measurement
    history in the state even where decisions do not read it (replays, tests).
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
        self.visible = visible
        self.keep_history = keep_history or visible == "history"
        self.llr = spec.estimate == "llr"
        self.grid = grid if grid is not None else make_grid(spec.n1, spec.n2, spec.cell_size)
        if visibility is None and spec.terrain is not None:
            from nats_jax.terrain import for_spec

            visibility = for_spec(spec.terrain)[1]
        self.policy: Policy = policy or make_policy(spec, self.grid, visibility)
        # A belief that reads the clip evidence (`belief.uses_clip`, e.g. nats_exact) is
        # called belief(prec, hy, params, clip) and its View carries the agent's clip sum.
        self.uses_clip = bool(getattr(self.policy.belief, "uses_clip", False))
        self.keep_clip = self.llr or self.uses_clip
        # Region sensing (DESIGN 11): one reading per action, a dense belief of the
        # measurement history's rows (visible ones by arrival time, `_rows`).
        self.dense = spec.sensing == "region"
        if self.dense:
            from nats_jax import region

            sq = region.squares(spec.n1, spec.n2, spec.sides)
            self._X = jnp.asarray(region.rows(self.grid, sq))
            self.keep_history = True
        tab = self.policy.table
        self._cells = jnp.asarray(tab.cells)
        self._band = jnp.asarray(tab.band)
        self._valid = jnp.asarray(tab.valid)
        self._pos = jnp.asarray(tab.pos)
        self._xy = jnp.asarray(self.grid.xy)

    # ---- pieces -----------------------------------------------------------------
    def _rows(self, s: State, n_rows: int, seen=None):
        """Region sensing: (Z (n_rows, M), u (n_rows,)) of the first n_rows measurements
        of the history, rows and readings over the noise standard deviation; rows not
        `seen` (n_rows,) or not yet measured (weight 0) are zero."""
        w, wy = s.w[:n_rows, 0], s.wy[:n_rows, 0]
        if seen is not None:
            w, wy = jnp.where(seen, w, 0.0), jnp.where(seen, wy, 0.0)
        sw = jnp.sqrt(w)
        Z = self._X[s.cells[:n_rows, 0]] * sw[:, None]
        return Z, jnp.where(w > 0, wy / jnp.where(w > 0, sw, 1.0), 0.0)

    def _visible(self, s: State, agent, now, pooled, n_rows=None):
        """(prec, hy, belief or None) of the measurements that reached `agent` by `now`
        (region sensing: the rows Z and readings u, see `_rows`); `pooled` is the pooled
        data's (prec, hy, belief), what every agent sees with visible="pooled"."""
        if self.visible == "pooled":
            return pooled
        if self.dense:
            return (*self._rows(s, n_rows, s.arrival[:n_rows, agent] <= now), None)
        if self.visible == "received":
            return s.rx_prec[agent], s.rx_hy[agent], None
        seen = (s.arrival[:, agent] <= now)[:, None]
        return (
            scatter(self.spec.M, s.cells, jnp.where(seen, s.w, 0.0)),
            scatter(self.spec.M, s.cells, jnp.where(seen, s.wy, 0.0)),
            None,
        )

    def _belief(self, prec, hy, clip, params: Params):
        """The policy's posterior of statistics (prec, hy[, clip])."""
        if self.uses_clip:
            return self.policy.belief(prec, hy, params, clip)
        return self.policy.belief(prec, hy, params)

    def _visible_clip(self, s: State, agent, now):
        """(M,) clip evidence of the readings that reached `agent` by `now` (as
        `_visible`), for a belief that reads it; else None."""
        if not self.uses_clip:
            return None
        if self.visible == "pooled":
            return s.clip
        if self.visible == "received":
            return s.rx_clip[agent]
        seen = (s.arrival[:, agent] <= now)[:, None]
        return scatter(self.spec.M, s.cells, jnp.where(seen, s.wc, 0.0))

    def _deliver(self, s: State, cells, w, wy, wc, arr):
        """Adds completed measurements (leading axis n, in order) to the pooled sums and,
        where kept, to every receiver that is not dropped (arrival < inf). Elementwise
        adds in measurement order. Returns (state, [pooled (prec, hy, clip) after each])."""
        M = self.spec.M
        if self.dense:  # the history holds the rows (`_write_history`)
            return s, []
        prec, hy, clip, rx_prec, rx_hy = s.prec, s.hy, s.clip, s.rx_prec, s.rx_hy
        rx_clip = s.rx_clip
        pooled = []
        for n in range(cells.shape[0]):
            dp, dh = scatter(M, cells[n], w[n]), scatter(M, cells[n], wy[n])
            prec, hy = prec + dp, hy + dh
            if self.keep_clip:
                dc = scatter(M, cells[n], wc[n])
                clip = clip + dc
            pooled.append((prec, hy, clip))
            if self.visible == "received":
                got = jnp.isfinite(arr[n]).astype(dp.dtype)[:, None]
                rx_prec, rx_hy = rx_prec + got * dp, rx_hy + got * dh
                if self.uses_clip:
                    rx_clip = rx_clip + got * dc
        s = s._replace(prec=prec, hy=hy, clip=clip, rx_prec=rx_prec, rx_hy=rx_hy, rx_clip=rx_clip)
        return s, pooled

    def _write_history(self, s: State, rows, cells, w, wy, wc, arr):
        """Rows `rows` (n,) of the history (row T and beyond: dropped)."""
        if not self.keep_history:
            return s
        return s._replace(
            cells=s.cells.at[rows].set(cells, mode="drop"),
            w=s.w.at[rows].set(w, mode="drop"),
            wy=s.wy.at[rows].set(wy, mode="drop"),
            arrival=s.arrival.at[rows].set(arr, mode="drop"),
            wc=s.wc.at[rows].set(wc, mode="drop") if self.keep_clip else s.wc,
        )

    def _decide(self, key, prec, hy, belief, s: State, agent, params: Params, clip=None):
        """Decision of one agent; returns (action, metres to its position, duration)."""
        kd, kt = jax.random.split(key)
        view = View(
            prec=prec, hy=hy, pos=s.pos[agent], agent=agent, count=s.count[agent], clip=clip
        )
        a = self.policy.decide(kd, view, params, belief)
        here, there = self._xy[s.pos[agent]], self._xy[self._pos[a]]
        dist = _hypot(there[0] - here[0], there[1] - here[1])
        u = jax.random.uniform(kt, (), minval=-1.0, maxval=1.0)
        dur = params.sense_time * (1.0 + params.jitter * u) + dist * params.inv_speed
        return a, dist, dur

    def _measure(self, key, s: State, agent, now, params: Params):
        """Completes `agent`'s task at `now`: per slot the statistics' weights w = 1/s,
        w y and the clip evidence (llr estimate; else None), and arrival times."""
        ko, kp = jax.random.split(key)
        a = jnp.maximum(s.action[agent], 0)  # -1 (no task yet): masked by the caller
        if self.dense:  # one reading x_a . beta + N(0, sigma2); its "cell" is the action
            n = jax.random.normal(ko, (), s.beta.dtype)
            y = (self._X[a] @ s.beta + jnp.sqrt(params.sigma2) * n)[None]
            cells, w = a[None], (1.0 / self.policy.belief_var(params)[:1]).astype(y.dtype)
        else:
            cells, valid = self._cells[a], self._valid[a]
            band = self._band[a]
            y = observe(
                ko,
                s.beta,
                cells,
                valid,
                params.band_var[band],
                params.mu_s,
                one_sided=self.spec.one_sided,
            )
            w = jnp.where(valid, 1.0 / self.policy.belief_var(params)[band], 0.0)
        wc = llr.clip_evidence(y, w, params.mu_s, self.spec.one_sided) if self.keep_clip else None
        J = self.spec.J
        dropped = _per_agent_uniform(kp, J) < params.p_drop
        arr = jnp.where(dropped, jnp.inf, now + params.latency)
        arr = jnp.where(jnp.arange(J) == agent, now, arr)
        return cells, w, w * y, wc, arr

    def estimate(self, prec, hy, clip, params: Params, belief=None):
        """bool (M,): the support the metrics score, of pooled statistics: the policy's
        estimate (DESIGN 8), or with `spec.estimate == "llr"` `llr.estimate`."""
        if self.llr:
            return llr.estimate(prec, hy, clip, params)
        if belief is None and self.uses_clip:
            belief = self._belief(prec, hy, clip, params)
        return self.policy.estimate(prec, hy, params, belief)

    def _record(
        self, s: State, prec, hy, clip, belief, agent, now, params: Params, valid=True
    ) -> Record:
        """Metrics of the pooled data after a completion; an event with no completion
        (every agent has failed) repeats them with agent -1 and time inf."""
        est = self.estimate(prec, hy, clip, params, belief)
        right = est == (s.beta > 0)
        return Record(
            full=jnp.all(right),
            partial=jnp.mean(right.astype(s.beta.dtype)),
            found=jnp.sum(est & (s.beta > 0), dtype=jnp.int32),
            agent=jnp.where(valid, agent, -1),
            action=jnp.where(valid, s.action[agent], -1),
            time=jnp.where(valid, now, jnp.inf),
            travel=s.travel,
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
        return jnp.minimum(configured, sampled)

    # ---- trial ------------------------------------------------------------------
    def init(self, key, params: Params) -> State:
        """Signal, empty history, and every active agent due to start at time 0."""
        spec, M, J, T = self.spec, self.spec.M, self.spec.J, self.spec.T
        Qn = 1 if self.dense else self._cells.shape[1]
        Ms = 0 if self.dense else M  # region sensing keeps no per-cell sums
        ftype = jnp.result_type(float)
        beta = sample_signal(stream(key, Stream.SIGNAL), M, params.k, params.mu_s)
        Jr = J if self.visible == "received" and not self.dense else 0
        Th = T if self.keep_history else 0
        Mc, Tc = (M, Th) if self.keep_clip else (0, 0)
        Jc = Jr if self.uses_clip else 0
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
            prec=jnp.zeros(Ms, ftype),
            hy=jnp.zeros(Ms, ftype),
            clip=jnp.zeros(Mc, ftype),
            rx_prec=jnp.zeros((Jr, Ms), ftype),
            rx_hy=jnp.zeros((Jr, Ms), ftype),
            rx_clip=jnp.zeros((Jc, Ms), ftype),
            cells=jnp.full((Th, Qn), 0 if self.dense else M, jnp.int32),
            w=jnp.zeros((Th, Qn), ftype),
            wy=jnp.zeros((Th, Qn), ftype),
            arrival=jnp.full((Th, J), jnp.inf, ftype),
            wc=jnp.zeros((Tc, Qn), ftype),
        )

    def _first_key(self, s: State, agent):
        """Key of an agent's first decision (at its start event)."""
        return jax.random.fold_in(stream(s.key, Stream.FIRST_DECISION), agent)

    def _pooled(self, s: State, n_rows, params: Params):
        """(prec, hy, posterior) of the pooled data (region sensing: rows Z, u)."""
        prec, hy = self._rows(s, n_rows) if self.dense else (s.prec, s.hy)
        return prec, hy, self._belief(prec, hy, None if self.dense else s.clip, params)

    def step_async(self, s: State, params: Params, n_rows=None):
        """One event: the earliest finisher completes, the metrics are recorded, and it
        decides its next task from what it sees (if tasks remain).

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
        cells, w, wy, wc, arr = self._measure(km, s, i, now, params)
        w, wy = jnp.where(valid, w, 0.0), jnp.where(valid, wy, 0.0)
        wc = None if wc is None else jnp.where(valid, wc, 0.0)[None]
        arr = jnp.where(valid, arr, jnp.inf)
        e = jnp.where(valid, s.done, T)  # row T: write dropped
        s, _ = self._deliver(s, cells[None], w[None], wy[None], wc, arr[None])
        s = self._write_history(s, e[None], cells[None], w[None], wy[None], wc, arr[None])
        s = s._replace(
            pos=jnp.where(me, self._pos[s.action[i]], s.pos),
            travel=s.travel + jnp.where(me, s.leg, 0.0),
            done=s.done + valid.astype(jnp.int32),
        )
        pooled = prec, hy, post = self._pooled(s, n_rows, params)
        rec = self._record(s, prec, hy, s.clip, post, i, now, params, valid)

        prec_i, hy_i, belief_i = self._visible(s, i, now, pooled, n_rows)
        kd = jnp.where(start, self._first_key(s, i), kd)
        clip_i = self._visible_clip(s, i, now)
        a, dist, dur = self._decide(kd, prec_i, hy_i, belief_i, s, i, params, clip_i)
        in_flight = jnp.sum(completes) - 1  # others' tasks that will still complete
        # Every active agent starts (T >= J); the start events all come first.
        go = start | (valid & (s.done + in_flight < T) & (now < s.fail[i]))
        at_i = jnp.arange(J) == i
        s = s._replace(
            action=jnp.where(at_i & go, a, s.action),
            finish=jnp.where(
                at_i, jnp.where(go, now + dur, jnp.where(valid, jnp.inf, s.finish)), s.finish
            ),
            leg=jnp.where(at_i, jnp.where(go, dist, 0.0), s.leg),
            count=s.count + (at_i & go).astype(jnp.int32),
        )
        return s, rec

    def step_sync(self, s: State, params: Params, n_rows=None):
        """One round: all running tasks complete (recorded in finish order), then the
        agents that still have tasks to start decide together at the round end."""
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
        cells, w, wy, wc, arr = jax.vmap(
            lambda j: self._measure(jax.random.fold_in(km, j), s, j, s.finish[j], params)
        )(order)
        w = jnp.where(running[:, None], w, 0.0)
        wy = jnp.where(running[:, None], wy, 0.0)
        wc = None if wc is None else jnp.where(running[:, None], wc, 0.0)
        arr = jnp.where(running[:, None], arr, jnp.inf)
        rows = jnp.where(running, s.done + jnp.arange(J), T)  # T: dropped write
        # Pooled statistics after each completion of the round, for the metrics.
        s, pooled = self._deliver(s, cells, w, wy, wc, arr)
        s = self._write_history(s, rows, cells, w, wy, wc, arr)
        new_pos = jnp.where(running, self._pos[s.action[order]], s.pos[order])
        s = s._replace(
            pos=s.pos.at[order].set(new_pos),
            travel=s.travel + jnp.where(completes, s.leg, 0.0),
            done=s.done + n_run,
        )
        if self.dense:  # the rows seen after each completion of the round
            Z, u = self._rows(s, n_rows)
            seen = jnp.arange(Z.shape[0]) < done0 + jnp.arange(1, J + 1)[:, None]
            cum_prec, cum_hy = Z * seen[..., None], u * seen
            cum_clip = jnp.zeros((J, 0), Z.dtype)
        else:
            cum_prec, cum_hy, cum_clip = (jnp.stack(x) for x in zip(*pooled))
        posts = jax.vmap(lambda p, h, c: self._belief(p, h, c, params))(cum_prec, cum_hy, cum_clip)
        rec = jax.vmap(
            lambda p, h, c, b, j, v: self._record(s, p, h, c, b, j, s.finish[j], params, v)
        )(cum_prec, cum_hy, cum_clip, posts, order, running)

        agents = jnp.arange(J)
        alive = (agents < params.n_agents) & (first | ((s.fail > R) & (n_run > 0)))
        rank = jnp.cumsum(alive) - 1  # the first remaining tasks go to the lowest indices
        go = alive & (s.done + rank < T)

        # Everything not dropped has arrived by the round end: the received sums are exact.
        keys = jax.vmap(
            lambda j: jnp.where(first, self._first_key(s, j), jax.random.fold_in(kd, j))
        )(agents)
        last = jax.tree.map(lambda x: x[-1], posts)
        pooled = cum_prec[-1], cum_hy[-1], last  # all of the round's data
        a, dist, dur = jax.vmap(
            lambda k, j: self._decide(
                k,
                *self._visible(s, j, R, pooled, n_rows),
                s,
                j,
                params,
                self._visible_clip(s, j, R),
            )
        )(keys, agents)
        s = s._replace(
            action=jnp.where(go, a, s.action),
            finish=jnp.where(go, R + dur, jnp.inf),
            leg=jnp.where(go, dist, 0.0),
            count=s.count + go,
        )
        return s, rec

    def row_buckets(self) -> tuple[int, ...]:
        """Region sensing: the history lengths a step's posteriors may use, multiples of
        16 * ceil(T / 128) up to T (at most 8 lengths, each a branch of the compiled
        step; the dense posterior costs O(rows^2 M) per EM sweep, so a trial pays
        about 0.4 of what T rows at every step would cost)."""
        T = self.spec.T
        step = 16 * -(-T // 128)
        return (*range(step, T, step), T)

    def segments(self, start: int, stop: int) -> list[tuple[int, int, int]]:
        """Region sensing: steps [start, stop) as (rows, first, end) runs of steps that
        use the same history length: step e reads at most e + 1 measurements in async
        mode, e * J in sync, and takes the first bucket (`row_buckets`) that holds them."""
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

    def step(self, s: State, params: Params, n_rows: int | None = None):
        """One scan step. n_rows (region sensing): history rows the posteriors read (all
        T by default; `segments` gives the fewest that hold every measurement by then)."""
        step = self.step_async if self.spec.mode == "async" else self.step_sync
        if not self.dense:
            return step(s, params)
        return step(s, params, n_rows=self.spec.T if n_rows is None else n_rows)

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
    estimate: Callable  # (prec, hy, clip, params) -> bool (M,): the support the metrics score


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

    def run(s: State, params: Params, length: int, start: int = 0):
        """`length` steps from step `start` (steps done before; region sensing reads
        only the history rows that can be filled by then, one scan per row count)."""
        if not sim.dense:
            return jax.lax.scan(lambda c, _: sim.step(c, params), s, None, length=length)
        recs = []
        for rows, lo, hi in sim.segments(start, start + length):
            step = functools.partial(sim.step, params=params, n_rows=rows)
            s, r = jax.lax.scan(lambda c, _, f=step: f(c), s, None, length=hi - lo)
            recs.append(r)
        return s, jax.tree.map(lambda *xs: jnp.concatenate(xs), *recs)

    def rollout(key, params: Params):
        s, rec = run(sim.init(key, params), params, steps)
        return s, sim.finish_records(rec, params)

    return Env(
        spec=spec,
        policy=sim.policy,
        n_steps=steps,
        init=sim.init,
        step=sim.step,
        run=run,
        finish=sim.finish_records,
        rollout=rollout,
        estimate=sim.estimate,
    )


# Names that moved out of this module when the runtime layer was split by concern.
_MOVED = {
    "program": "programs",
    "Program": "programs",
    "stack_params": "programs",
    "SHARED": "programs",
    "CELL_AXES": "programs",
    "run_cell": "runner",
    "run_cells": "runner",
    "CellResult": "runner",
    "bytes_per_trial": "runner",
    "trace_trial": "trace",
    "Trace": "trace",
}


def __getattr__(name):  # `simulate.run_cell` and the like keep working
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(f"nats_jax.{_MOVED[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
