"""The event loop's components (model §6-8, §16), each picked once per program.

A switch of the loop that changes which parts of the trial state exist is a component
here: a small bundle of pure functions that owns its part of `simulate.State`
(`EMPTY`, `nats_jax.types.Empty`, where it keeps nothing, so no field has a leading
axis of length 0), chosen when the loop is built (`simulate.Simulator`) and called
without asking which it is:

- `Seen`: what a deciding agent's data are (model §6): the pooled data ("pooled"), its
  running received sums ("received", `State.rx`) or the history rows that reached it
  ("history", read from the log).
- `Clip`: the clip evidence of one-sided readings (`llr.clip_evidence`), pooled in
  `State.clip`, kept where the llr estimate or a belief that reads it needs it.
- `Keep`: the measurement log (`State.log`), kept where decisions, a history-read
  sensor or a replay read it.
- `Scoring`: the support the metrics score (model §8): the policy's estimate, the llr
  estimate, or both where each cell picks one (`Params.llr`).
- `World` and `Aging`: the targets' walk and the running sums' forgetting and
  prediction between events (model §16); a static world and no aging change nothing.

The parts a component owns are pytrees that `jax.tree.map` walks together with the
values a phase adds to them, so an absent part (`EMPTY`, a pytree with no leaves) takes
no code. Each component's functions have a named contract (a Protocol below: its
signature and shapes, M cells, Q slots of one reading, J agents, T history rows).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from nats_jax import llr, motion
from nats_jax.sensing import History, scatter
from nats_jax.types import EMPTY, Empty, Params, Predict
from nats_jax.world import noise_one_sided


def in_order(one, carry, xs):
    """`jax.lax.scan(one, carry, xs)` over xs's leading axis (a step's completions, in
    order): one traced body however many a sync round has; a single completion (async)
    calls `one` once, unscanned, so its program holds no loop."""
    if jax.tree.leaves(xs)[0].shape[0] == 1:
        carry, y = one(carry, jax.tree.map(lambda x: x[0], xs))
        return carry, jax.tree.map(lambda x: x[None], y)
    return jax.lax.scan(one, carry, xs)


class Log(NamedTuple):
    """The measurement history (`State.log`): T rows in completion order (rows not yet
    written weigh 0)."""

    measured: jax.Array  # int32 (T,) the action of measurement t (0: none yet)
    w: jax.Array  # (T, Q) 1/s per slot (0 for invalid)
    wy: jax.Array  # (T, Q) y/s per slot
    arrival: jax.Array  # (T, J) time measurement t reaches agent i (inf: not yet / never)
    clip: jax.Array | Empty  # (T, Q) clip evidence per slot where it is kept, else EMPTY

    @property
    def history(self) -> History:
        """The rows as a sensor reads them (`nats_jax.sensing.History`)."""
        return History(self.measured, self.w, self.wy)


class Received(NamedTuple):
    """Every agent's received data (`State.rx`, visible "received"): delivery taken as
    instantaneous, exact whenever latency is 0, and in sync mode."""

    sums: Any  # (J, ...) the running sums each agent has received
    clip: jax.Array | Empty  # (J, M) the clip evidence it has received, where its belief
    #                          reads it; else EMPTY


# ---- the clip evidence --------------------------------------------------------------
class ClipInit(Protocol):
    """init(M, dtype) -> the part: zeros (M,) where the clip evidence is kept, else EMPTY."""

    def __call__(self, M: int, dtype: Any) -> jax.Array | Empty: ...


class ClipEvidence(Protocol):
    """evidence(y, w, params) -> (Q,): the clip evidence of one reading's slots (y, w
    (Q,) its readings and weights 1/s); EMPTY where none is kept."""

    def __call__(self, y: jax.Array, w: jax.Array, params: Params) -> jax.Array | Empty: ...


class ClipAdd(Protocol):
    """add(clip, cells, wc) -> (clip, dc): the part with one reading's evidence wc (Q,)
    added on its cells (Q,), and what it adds, dc (M,) (the part and EMPTY where none is
    kept)."""

    def __call__(
        self, clip: jax.Array | Empty, cells: jax.Array, wc: jax.Array | Empty
    ) -> tuple: ...


class Clip(NamedTuple):
    """The pooled clip evidence (`State.clip`: (M,) where kept, else EMPTY)."""

    init: ClipInit
    evidence: ClipEvidence
    add: ClipAdd


def clip_part(kept: bool, one_sided: bool | None) -> Clip:
    """Clip evidence kept (`kept`: the llr estimate, or a belief that reads it) or not."""
    if not kept:
        return Clip(
            lambda M, dtype: EMPTY, lambda y, w, params: EMPTY, lambda c, cells, wc: (c, EMPTY)
        )

    def evidence(y, w, params):
        return llr.clip_evidence(y, w, params.mu_s, noise_one_sided(one_sided, params))

    def add(clip, cells, wc):
        dc = scatter(clip.shape[0], cells, wc)
        return clip + dc, dc

    return Clip(lambda M, dtype: jnp.zeros(M, dtype), evidence, add)


# ---- the measurement log ------------------------------------------------------------
class LogInit(Protocol):
    """init(T, Q, J, dtype, clip) -> the part: an empty Log of T rows (its clip EMPTY
    where the clip part `clip` is), or EMPTY where no log is kept."""

    def __call__(
        self, T: int, Q: int, J: int, dtype: Any, clip: jax.Array | Empty
    ) -> Log | Empty: ...


class LogWrite(Protocol):
    """write(log, rows, new) -> log: the Log `new` of n readings written at rows (n,)
    (row T and beyond: dropped); EMPTY stays EMPTY."""

    def __call__(self, log: Log | Empty, rows: jax.Array, new: Log) -> Log | Empty: ...


class Keep(NamedTuple):
    """The measurement log (`State.log`: a Log where kept, else EMPTY)."""

    init: LogInit
    write: LogWrite


def keep_part(kept: bool) -> Keep:
    """The log kept (decisions or the sensor read the history, or a replay) or not."""
    if not kept:
        return Keep(lambda T, Q, J, dtype, clip: EMPTY, lambda log, rows, new: log)

    def init(T, Q, J, dtype, clip):
        wc = jax.tree.map(lambda _: jnp.zeros((T, Q), dtype), clip)  # EMPTY where no clip
        z = jnp.zeros((T, Q), dtype)
        return Log(jnp.zeros(T, jnp.int32), z, z, jnp.full((T, J), jnp.inf, dtype), wc)

    def write(log, rows, new):
        return jax.tree.map(lambda h, x: h.at[rows].set(x, mode="drop"), log, new)

    return Keep(init, write)


# ---- what a deciding agent sees -------------------------------------------------------
class SeenInit(Protocol):
    """init(sums, J, M, dtype) -> the part: every agent's received sums (a Received of
    sums with a leading (J,) axis) for "received", else EMPTY."""

    def __call__(self, sums: Any, J: int, M: int, dtype: Any) -> Received | Empty: ...


class Deliver(Protocol):
    """deliver(rx, d, dc, arrival) -> rx: the part with one reading's sums d (and clip
    evidence dc (M,), or EMPTY) added for every receiver it reaches (arrival (J,) < inf)."""

    def __call__(
        self, rx: Received | Empty, d: Any, dc: jax.Array | Empty, arrival: jax.Array
    ) -> Received | Empty: ...


class SeenPredict(Protocol):
    """predict(rx, fn, dt, params) -> rx: every agent's received sums moved dt (()) on
    by the policy's prediction fn (`Policy.predict`)."""

    def __call__(
        self, rx: Received | Empty, fn: Predict, dt: jax.Array, params: Params
    ) -> Received | Empty: ...


class SeenView(Protocol):
    """view(s, agent, now, pooled, n_rows) -> (stats, belief or None, clip or None): the
    data that reached `agent` (int32 ()) by `now` (()) in the trial state s
    (`simulate.State`), read on n_rows (int) history rows; `pooled` is the pooled data's
    (stats, belief, clip); clip (M,) for a belief that reads it."""

    def __call__(
        self, s: Any, agent: jax.Array, now: jax.Array, pooled: tuple, n_rows: int
    ) -> tuple: ...


class Seen(NamedTuple):
    """Where a deciding agent's data come from (`simulate.visible_source`), and the
    part of the state that keeps them (`State.rx`)."""

    name: str  # "pooled" | "received" | "history" (the program variant, `checks`)
    init: SeenInit
    deliver: Deliver
    predict: SeenPredict
    view: SeenView


def seen_part(name: str, model, *, clip_belief: bool, forget, cells, M: int) -> Seen:
    """The `Seen` of source `name` for a sensor's belief model; clip_belief: the belief
    reads the clip evidence; forget: model §16's tau (None: off); cells: (A, Q) the
    action table's cells (the clip of history rows)."""

    def nothing(rx, *_):
        return rx

    if name == "pooled":

        def view_pooled(s, agent, now, pooled, n_rows):
            stats, post, clip = pooled
            return stats, post, clip if clip_belief else None

        return Seen(name, lambda sums, J, M, dtype: EMPTY, nothing, nothing, view_pooled)
    if name == "received":
        return _received(clip_belief)

    def view_history(s, agent, now, pooled, n_rows):
        log = s.log
        seen = log.arrival[:, agent] <= now
        hist, wc = log.history, log.clip
        if forget is not None:  # model §16: a row weighs exp(-age / tau)
            t = jnp.where(seen, jnp.min(log.arrival, axis=1), now)  # completion times
            f = jnp.where(seen, jnp.exp(-(now - t) / forget), 0.0)[:, None]
            hist, wc = (
                History(log.measured, log.w * f, log.wy * f),
                jax.tree.map(lambda x: x * f, wc),
            )
        clip = None
        if clip_belief:  # one-hot cells: the slots' cells from the action table
            c = jnp.asarray(cells)[log.measured]
            clip = scatter(M, c, jnp.where(seen[:, None], wc, 0.0))
        return model.gather(hist, seen, n_rows), None, clip

    return Seen(name, lambda sums, J, M, dtype: EMPTY, nothing, nothing, view_history)


def _received(clip_belief: bool) -> Seen:
    def init(sums, J, M, dtype):
        rx = jax.tree.map(lambda x: jnp.zeros((J,) + x.shape, x.dtype), sums)
        return Received(rx, jnp.zeros((J, M), dtype) if clip_belief else EMPTY)

    def deliver(rx, d, dc, arrival):
        got = jnp.isfinite(arrival)[:, None]
        add = Received(d, dc if clip_belief else EMPTY)
        return jax.tree.map(lambda r, x: r + got.astype(x.dtype) * x, rx, add)

    def predict(rx, fn, dt, params):
        clip = rx.clip if clip_belief else None
        sums, _ = jax.vmap(lambda x, y: fn(x, y, dt, params))(rx.sums, clip)
        return rx._replace(sums=sums)

    def view(s, agent, now, pooled, n_rows):
        stats = jax.tree.map(lambda x: x[agent], s.rx.sums)
        return stats, None, s.rx.clip[agent] if clip_belief else None

    return Seen("received", init, deliver, predict, view)


# ---- what the metrics score -----------------------------------------------------------
class ScoreEstimate(Protocol):
    """estimate(stats, clip, params, belief=None) -> bool (M,): the support the metrics
    score of the statistics `stats` (clip (M,) their clip evidence, or EMPTY; belief the
    policy's posterior of them, None: computed)."""

    def __call__(self, stats: Any, clip: Any, params: Params, belief: Any = None) -> jax.Array: ...


class ScoreEstimates(Protocol):
    """estimates(stats, clip, params, belief) -> [bool (M,)]: what a record scores, one
    support or (a program for both estimates) [policy, llr]."""

    def __call__(self, stats: Any, clip: Any, params: Params, belief: Any) -> list: ...


class Pick(Protocol):
    """pick(xs) -> the record's field: xs[0], or the pair stacked (2, ...)."""

    def __call__(self, xs: list) -> Any: ...


class Scoring(NamedTuple):
    """The support the metrics score, of pooled statistics (model §8)."""

    estimate: ScoreEstimate
    estimates: ScoreEstimates
    pick: Pick


def scoring(kind: str | None, policy_estimate: ScoreEstimate) -> Scoring:
    """kind: "llr" (`llr.estimate`, per-cell statistics), "policy" (`policy_estimate`
    (stats, clip, params, belief)), or None: both, each cell's traced `params.llr`
    picking what `estimate` returns."""

    def of_llr(stats, clip, params, belief=None):
        return llr.estimate(stats.prec, stats.hy, clip, params)

    if kind == "llr":
        return Scoring(of_llr, lambda *a: [of_llr(*a)], lambda x: x[0])
    if kind == "policy":
        return Scoring(policy_estimate, lambda *a: [policy_estimate(*a)], lambda x: x[0])

    def either(stats, clip, params, belief=None):
        est = policy_estimate(stats, clip, params, belief)
        return jnp.where(params.llr, of_llr(stats, clip, params), est)

    def estimates(stats, clip, params, belief):
        return [either(stats, clip, params._replace(llr=x), belief) for x in (0, 1)]

    return Scoring(either, estimates, jnp.stack)


# ---- the world and the sums between events (model §16) --------------------------------
class Moves(Protocol):
    """moves(keys, beta, t0, times, live, params) -> (n, M): the world at each of n
    completions at times (n,) (live bool (n,): those that really complete) from beta
    (M,) at t0 (()), keys (n, 2) their walks' (a static world: beta each time)."""

    def __call__(
        self, keys: jax.Array, beta: jax.Array, t0: jax.Array, times: jax.Array,
        live: jax.Array, params: Params,
    ) -> jax.Array: ...  # fmt: skip


class Supports(Protocol):
    """supports(beta, ests, pick) -> dict: the Record fields of the supports (the true
    one of beta (M,), the estimates ests [bool (M,)] picked by `pick`; {} in a static
    world)."""

    def __call__(self, beta: jax.Array, ests: list, pick: Pick) -> dict: ...


class World(NamedTuple):
    """The targets between events: still, or a walk (`world.motion`)."""

    moves: Moves
    supports: Supports


def world_part(walk: bool, n1: int, n2: int, max_steps) -> World:
    """A static world, or model §16's walk of the targets (a key per completion)."""
    if not walk:

        def still(keys, beta, t, times, live, params):
            return jnp.broadcast_to(beta, times.shape + beta.shape)

        return World(still, lambda beta, ests, pick: {})

    def move(key, beta, t0, t1, live, params):
        mean = params.move_rate * jnp.where(live, t1 - t0, 0.0)
        occ = motion.walk(key, beta > 0, n1, n2, mean.astype(beta.dtype), max_steps)
        return jnp.where(occ, jnp.max(beta), 0.0).astype(beta.dtype)

    def moves(keys, beta, t, times, live, params):
        def one(carry, x):
            beta, t = carry
            key, time, lv = x
            beta = move(key, beta, t, time, lv, params)
            return (beta, jnp.where(lv, time, t).astype(t.dtype)), beta

        return in_order(one, (beta, t), (keys, times, live))[1]

    def supports(beta, ests, pick):  # for the host's OSPA and the tracks
        return dict(truth=jnp.packbits(beta > 0), est=pick([jnp.packbits(e) for e in ests]))

    return World(moves, supports)


class Aging(Protocol):
    """age(sums, clip, rx, dt, params) -> (sums, clip, rx): the pooled sums, the pooled
    clip evidence and every agent's received sums dt (()) later (model §16)."""

    def __call__(self, sums: Any, clip: Any, rx: Any, dt: jax.Array, params: Params) -> tuple: ...


def aging_part(forget, predict: Predict | None, seen: Seen, clip_belief: bool) -> Aging:
    """model §16's forgetting (every reading's weight times exp(-dt / tau)) and then the
    policy's prediction, of the pooled and the received sums; neither: unchanged."""
    if forget is None and predict is None:
        return lambda sums, clip, rx, dt, params: (sums, clip, rx)

    def age(sums, clip, rx, dt, params):
        if forget is not None:
            f = jnp.exp(-dt / forget)
            sums, clip, rx = jax.tree.map(lambda x: x * f.astype(x.dtype), (sums, clip, rx))
        if predict is not None:
            sums, _ = predict(sums, clip if clip_belief else None, dt, params)
            rx = seen.predict(rx, predict, dt, params)
        return sums, clip, rx

    return age
