"""CAST: cost-aware lookahead by tree search over a Thompson sample (model §15).

Each decision: NATS's belief and Thompson sample (binarized as NATS's; drawn with the
decision key itself, so at the same key CAST and NATS plan against the same beta_t),
then `mctx.gumbel_muzero_policy` over the agent's next actions, `cast.simulations`
simulations, paths of at most `cast.depth` imagined actions. The model of an imagined
step is the sensor's own (`nats_jax.sensing`): the reading of action a under beta_t
(`Sensor.measure`, or a team agent's reading at the node's position), detector
threshold applied; its statistics added to the node's (`BeliefModel.add` for running
sums; for row statistics the reading's row is written into one of `cast.depth` spare
rows, `BeliefModel.gather` of the one reading); the posterior of the result with the
root's prior variances Gamma held (`BeliefModel.fixed`). The step's reward is

    Err(node) - Err(child) - lambda (dist / speed + sense_time),   Err = ||beta_t - mu||^2

with mu the frozen-Gamma posterior mean, dist the metres from the node's position to
the action's and the duration the simulator's (`Sensor.travel`: the sensor's
`distances`, `sim.speed` or a team agent's speed multiple; the jitter at its mean 0)
and lambda = `reward.cost`. A node branches over `cast.branches` (K) of its candidate
actions C (`reward.candidates` with `reward.radius`): `branch_set`, the Pareto front of
(L, dur) first, then the best by L and by the score in turn (`cast.branching=prior`:
the K best by the prior alone, the ablation). Prior logits: minus `prior_score`,
L/mean_C(L) + alpha dist/mean_C(dist) + lambda dur/mean_C(dur), dist and dur the
sensor's (`cast.prior_cost=false` drops the lambda term), others masked; leaf value 0,
discount 1.

Modelling choices model §15 leaves open:
- A node searches K = `cast.branches` actions (fewer where the table has fewer), not A:
  an interior node's selection over all A actions would spread over a nearly flat prior
  (L varies little around its mean), and mctx's per-simulation work is O(A) per node:
  with A = 1,024 (16 x 16 pyramid) mctx alone took 8.6 ms per decision in a batch of
  128 trials, 11x the whole search over K = 16.
- `gumbel_scale` 0: the root's considered actions are the 16 best by the prior (mctx's
  `max_num_considered_actions`) and the choice is argmax(prior logit + sigma(q)) among
  them; the Thompson sample is the exploration. With Gumbel noise of scale 1 on logits
  that span a few hundredths (L varies little around its mean), the 16 actions would be
  close to a uniform pick among the A.
- No risk term (`reward.risk` does not enter) and no mission-budget look-ahead (the
  budget still ends the trial, model §13).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mctx
import numpy as np

from nats_jax import reward, sbl
from nats_jax.policies import nats
from nats_jax.sensing import History, Sensor, SensorError
from nats_jax.types import Params, Policy, Spec, View, policy


class Node(NamedTuple):
    """A search node's state (mctx's embedding), per agent."""

    stats: Any  # the sensor's statistics: the agent's visible data and the imagined readings
    pos: jax.Array  # int32 () the cell the agent stands on
    time: jax.Array  # () simulated time spent since the root
    n: jax.Array  # int32 () imagined readings so far
    err: jax.Array  # () Err = ||beta_t - mu||^2 of the frozen-Gamma posterior mean
    acts: jax.Array  # int32 (K,) the node's branches: its K actions of highest prior


class Model(NamedTuple):
    """The imagined step of model §15 over one sensor: pure functions, per agent."""

    root: Any  # (key, view, post, params) -> (beta_t, Node, logits (K,), valid (K,))
    step: Any  # (key, beta_t, post0, agent, node, a, params) -> (reward, Node, logits (K,))
    K: int  # branches per node


# A decision of the default search (32 simulations) took 26 NATS decisions' time at
# 16 x 16 (701 against 18,461 decisions/s, docs/results/cast.md): per simulation 26/32.
WORK_PER_SIMULATION = 26 / 32


def sizes(spec: Spec, stats_bytes: int, row_bytes: int, K: int):
    """("cast.simulations", work, bytes) of one agent's decision (`Policy.sizes`): the time of
    cast.simulations simulations (WORK_PER_SIMULATION each, in NATS decisions), and
    mctx's tree, held at once: simulations + 1 nodes, each an embedding (`Node`: the
    agent's statistics, stats_bytes, plus cast.depth spare rows of row_bytes for row
    statistics; 4 scalars and K branches) and 5 numbers per node and 6 per branch of 4
    bytes (visits, values, parents, rewards, ...), twice (the search loop's carry is
    updated out of place)."""
    nodes = spec.cast_simulations + 1
    node = stats_bytes + spec.cast_depth * row_bytes + 4 * (4 + K)
    per_node = node + 4 * (5 + 6 * K)
    return "cast.simulations", WORK_PER_SIMULATION * spec.cast_simulations, 2 * nodes * per_node


def pareto_front(L, dur, cand, order=None):
    """bool (A,): the candidates that no other candidate beats on both counts, a lower
    expected error L and a shorter task duration (model §15). Sorted by duration, an
    action is on the front when its L is at most the least L of the candidates strictly
    shorter than it (ties in duration do not dominate). order: int (A,) the actions in
    non-decreasing duration (a row of `duration_order`, which saves the sort: XLA CPU
    sorts 1,024 floats in 120-240 us, 5-50 times a top-K); None: sorted here."""
    big = jnp.asarray(jnp.inf, L.dtype)
    Lc = jnp.where(cand, L, big)  # a non-candidate dominates nothing
    order = jnp.argsort(dur, stable=True) if order is None else order
    ds, Ls = dur[order], Lc[order]
    before = jnp.concatenate([big[None], jax.lax.cummin(Ls)[:-1]])  # least L of those before
    n = ds.shape[0]
    new = jnp.concatenate([jnp.ones(1, bool), ds[1:] != ds[:-1]])
    first = jax.lax.cummax(jnp.where(new, jnp.arange(n), 0))  # the first of each tie
    on = Ls <= before[first]
    return jnp.zeros_like(cand).at[order].set(on) & cand


ORDER_MAX = 1 << 20  # entries of the largest `duration_order` table kept (4 MiB)


def duration_order(sensor: Sensor, M: int):
    """int32 (M, A): for each cell an agent can stand on, the actions by non-decreasing
    metres (`Sensor.distances`, stable), hence by task duration, which is affine in the
    metres with a non-negative time per metre (`Sensor.travel`) for every agent and
    params; None where M x A > ORDER_MAX (the front then sorts per node)."""
    A = int(sensor.table.pos.size)
    if M * A > ORDER_MAX:
        return None
    with jax.ensure_compile_time_eval():
        d = np.asarray(jax.vmap(sensor.distances)(jnp.arange(M, dtype=jnp.int32)))
    return jnp.asarray(np.argsort(d, axis=1, kind="stable").astype(np.int32))


def prior_score(L, dist, dur, cand, alpha, lam):
    """The cost-weighted one-step score (lower is better) of every action:
    L/mean_C(L) + alpha dist/mean_C(dist) + lambda dur/mean_C(dur), means over the
    candidates C; a zero mean leaves its term unscaled (model §15; alpha is NATS's
    travel weight, lambda = reward.cost). The prior logits are its negation."""
    c = jnp.maximum(jnp.sum(cand, dtype=jnp.int32), 1).astype(L.dtype)

    def n(x):
        m = reward.fixed_sum(jnp.where(cand, x, 0.0)) / c
        return x / jnp.where(m > 0, m, 1.0)

    return n(L) + alpha * n(dist) + lam * n(dur)


def branch_set(L, dur, score, cand, K: int, order=None):
    """int (K,): a node's branches (model §15): the Pareto front of (L, dur) over the
    candidates, best score first; then, until K, the rest in turn by rank of L and by rank
    of score (the r-th best by L, then the r-th best by score, r = 0, 1, ...; an action
    already in is skipped); candidates before non-candidates (lowest index first), which
    only fill a set that has fewer than K candidates. One sort of the A actions (the
    front's); the rest are top-K selections: K of each order suffice, since the first r
    pairs hold at least r + 1 distinct actions."""
    low = jnp.asarray(-jnp.inf, L.dtype)
    front = pareto_front(L, dur, cand, order)
    _, f = jax.lax.top_k(jnp.where(front, -score, low), K)  # the front, best score first
    _, by_l = jax.lax.top_k(jnp.where(cand, -L, low), K)
    _, by_s = jax.lax.top_k(jnp.where(cand, -score, low), K)
    order = jnp.concatenate([f, jnp.stack([by_l, by_s], axis=1).reshape(-1)])  # (3K,)
    keep = jnp.concatenate([front[f], jnp.ones(2 * K, bool)])
    n = order.shape[0]
    same = (order[:, None] == order[None, :]) & keep[None, :]
    earlier = jnp.arange(n)[None, :] < jnp.arange(n)[:, None]
    keep &= ~jnp.any(same & earlier, axis=1)  # the first of each action only
    _, pick = jax.lax.top_k(jnp.where(keep, -jnp.arange(n), -n), K)  # the first K kept
    return order[pick]


def _sq_err(bt, mu):
    d = bt - mu
    return reward.fixed_sum(d * d)


def model(spec: Spec, sensor: Sensor) -> Model:
    """model §15's search model on `sensor` (see the module docstring); SensorError
    where the sensor's belief has no frozen-Gamma posterior (`BeliefModel.fixed`)."""
    bm = sensor.model
    if bm.fixed is None:
        raise SensorError(
            f"policy 'cast' needs a posterior with Gamma held (BeliefModel.fixed); "
            f"sensor {sensor.name!r} has none"
        )
    p = nats.parts(spec, sensor)
    depth = spec.cast_depth
    K = min(spec.cast_branches, sensor.table.pos.size)
    pareto = spec.cast_branching == "pareto"
    orders = duration_order(sensor, spec.M) if pareto else None
    prior_cost = spec.cast_prior_cost
    at = jnp.asarray(sensor.table.pos)

    def expected(bt, post, stats, pos, agent, params):
        """(L (A,), valid (A,)) at a node: model §4 / 11's expected error, the valid
        actions of the agent standing at pos."""
        view = View(stats, pos, agent, jnp.int32(0))
        return p.error(bt, post, stats, view, params), p.valid_of(view, params)

    def logits_of(L, valid, pos, agent, params):
        """(the node's K branches, their prior logits, in C): `branch_set` over the
        candidates C (`reward.candidates` with `reward.radius`) of the agent at pos."""
        dist, dur = sensor.travel(agent, pos, None, params)  # the jitter's mean, 0
        cand = reward.candidates(dist, valid, params.radius)
        s = prior_score(L, dist, dur, cand, params.alpha, params.cost if prior_cost else 0.0)
        order = None if orders is None else orders[pos]
        acts = branch_set(L, dur, s, cand, K, order) if pareto else jax.lax.top_k(-s, K)[1]
        acts = acts.astype(jnp.int32)
        ok = cand[acts]
        return acts, jnp.where(ok, -s[acts], jnp.finfo(L.dtype).min), ok

    def root(key, view: View, post, params: Params):
        bt = p.sample(key, view, post, params)
        stats = view.stats
        if not bm.running:  # spare rows for the imagined readings, zero until written
            stats = jax.tree.map(
                lambda x: jnp.concatenate([x, jnp.zeros((depth,) + x.shape[1:], x.dtype)]),
                stats,
            )
        L, valid = expected(bt, post, view.stats, view.pos, view.agent, params)
        acts, logits, ok = logits_of(L, valid, view.pos, view.agent, params)
        f = bt.dtype
        err = _sq_err(bt, bm.mean(post))
        node = Node(stats, view.pos, jnp.zeros((), f), jnp.int32(0), err, acts)
        return bt, node, logits, ok

    def add(stats, n, a, c, w, wy):
        if bm.running:
            return jax.tree.map(jnp.add, stats, bm.add(c, w, wy))
        one = bm.gather(History(a[None], w[None], wy[None]), jnp.ones(1, bool), 1)
        R0 = jax.tree.leaves(stats)[0].shape[0] - depth
        return jax.tree.map(
            lambda x, r: jax.lax.dynamic_update_slice_in_dim(x, r.astype(x.dtype), R0 + n, 0),
            stats,
            one,
        )

    def step(key, bt, post0, agent, node: Node, a, params: Params):
        c, w, y = sensor.reading(key, bt, a, params, agent, node.pos, p.belief_var(params))
        stats = add(node.stats, node.n, a, c, w, w * y)
        post = bm.fixed(post0, stats)
        err = _sq_err(bt, bm.mean(post))
        _, dur = sensor.travel(agent, node.pos, a, params)  # jitter's mean, 0
        r = node.err - err - params.cost * dur
        L, valid = expected(bt, post, stats, at[a], agent, params)
        acts, logits, _ = logits_of(L, valid, at[a], agent, params)
        child = Node(stats, at[a], node.time + dur, node.n + 1, err, acts)
        return r, child, logits

    return Model(root, step, K)


def make(spec: Spec, sensor: Sensor) -> Policy:
    """CAST over the sensor's actions (model §15): NATS's belief and estimate, the
    decision by `mctx.gumbel_muzero_policy` over `model`'s imagined steps."""
    m = model(spec, sensor)
    base = nats.parts(spec, sensor)

    def recurrent_fn(ctx, key, action, emb: Node):
        bt, post0, agent, params = ctx

        def one(k, i, node):  # branch i of the node: its action node.acts[i]
            return m.step(k, bt, post0, agent, node, node.acts[i], params)

        keys = jax.random.split(key, action.shape[0])
        r, child, logits = jax.vmap(one)(keys, action, emb)
        zero = jnp.zeros_like(r)
        out = mctx.RecurrentFnOutput(
            reward=r, discount=jnp.ones_like(r), prior_logits=logits, value=zero
        )
        return out, child

    def decide(key, view: View, post, params: Params):
        bt, node, logits, ok = m.root(key, view, post, params)
        batch = lambda x: x[None]  # noqa: E731 - mctx searches a batch: here one agent
        root = mctx.RootFnOutput(
            prior_logits=batch(logits),
            value=jnp.zeros((1,), logits.dtype),
            embedding=jax.tree.map(batch, node),
        )
        out = mctx.gumbel_muzero_policy(
            (bt, post, view.agent, params),
            jax.random.fold_in(key, 1),
            root,
            recurrent_fn,
            num_simulations=spec.cast_simulations,
            invalid_actions=batch(~ok),
            max_depth=spec.cast_depth,
            gumbel_scale=0.0,
        )
        return node.acts[out.action[0]]

    def estimate(post, params: Params):
        return sbl.support_estimate(sensor.model.mean(post))

    return policy(
        base.table, base.belief, decide, estimate, base.belief_var, sensor=sensor,
        label="CAST", color="tab:pink", teams=True,
        sizes=lambda spec, stats_bytes, row_bytes: sizes(spec, stats_bytes, row_bytes, m.K),
    )  # fmt: skip
