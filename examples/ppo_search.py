"""A learned search policy: PPO on nats_jax's environment (model §14), then evaluated
through `nats-sim` as a user policy (docs/results/learned.md).

Train (PureJaxRL's structure: vmapped environments, one jitted update of rollout, GAE
and minibatch epochs; optax, a flax network) over the 9 shapes of CELLS in turn, each
trial's k drawn from Config.k, then evaluate beside the built-ins:

    .venv/bin/python examples/ppo_search.py --minutes 50         # writes PARAMS, CURVE
    PYTHONPATH=examples nats-sim policy=ppo_search grid.n1=8 grid.n2=8 k=2 J=2 T=40 \\
        trials=500
    bash examples/ppo_search_eval.sh                             # the page's comparison

One network is shared by all agents and all grids: it reads the deciding agent's
observation as `SearchEnv.image` (n2, n1, C) plus six features per action
(`action_features`: four view sums of the posterior, and NATS's score for a Thompson
sample and for the posterior mean) and scores every action with one small MLP shared by
the actions (`Net`: action 4 c + d is direction d at cell c, the table's order) minus
beta times NATS's score, so it starts as a softened NATS; invalid actions are masked,
and a value head reads the pooled features. The image's t channel is the agent's own
decisions times J over T (what a `View` holds, so the policy reads the same inputs in
`nats-sim`, where it decides from the View). Reward: the environment's (the decrease in
misclassified cells) plus 1 for every measurement after which the estimate is exact,
whose sum is T times the area under the trial's full-recovery curve, what the
evaluation compares.

As a policy module (`make(spec, sensor)`), it loads the parameters from
$PPO_SEARCH_PARAMS (default: PARAMS beside this file), saved with the cells they were
trained on (`save`), and refuses in one line a grid outside the training grids (unless
$PPO_SEARCH_ANY_GRID=1), a file of another network or with a value that is not finite
(`load`); the belief and estimate are SBL's, as rnd's and nats's. `--report` draws the
learning curves beside evaluated runs; `--why` measures where policies differ.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization

from nats_jax import sbl
from nats_jax.sensing import Sensor
from nats_jax.types import Params, Policy, Spec, View, policy

HERE = os.path.dirname(os.path.abspath(__file__))
PARAMS = os.path.join(HERE, "ppo_search_params.msgpack")
CURVE = os.path.join(HERE, "ppo_search_curve.json")
GREEDY = os.environ.get("PPO_SEARCH_GREEDY", "0") == "1"


def patches(x):
    """(..., n2, n1, C) -> (..., n2, n1, 9 C): each cell's 3 x 3 neighbourhood (zero
    padded), so a 3 x 3 convolution is one matrix product (faster on CPU than XLA's
    convolution and its gradient)."""
    pad = [(0, 0)] * (x.ndim - 3) + [(1, 1), (1, 1), (0, 0)]
    xp = jnp.pad(x, pad)
    n2, n1 = x.shape[-3], x.shape[-2]
    shifts = [xp[..., i : i + n2, j : j + n1, :] for i in range(3) for j in range(3)]
    return jnp.concatenate(shifts, axis=-1)


class Net(nn.Module):
    """(image (n2, n1, C), action features (A, F)) -> (logits (A,), value ()), action a at
    cell a // per (the table's order): two 3 x 3 convolutions of the image, then per
    action its cell's features, the image's mean features, its direction and its own
    features, scored by a small per-action MLP (the same weights for every action),
    plus `beta` times minus the action's NATS score (feature 4, `action_features`): at
    a large beta the policy is NATS's, and training moves it from there. Its weights
    are per cell and per action, so it reads any grid."""

    per: int = 4
    width: int = 32
    beta0: float = 30.0

    @nn.compact
    def __call__(self, x, f):
        h = nn.relu(nn.Dense(self.width)(patches(x)))
        h = nn.relu(nn.Dense(self.width)(patches(h)))
        lead = h.shape[:-3]
        h = h.reshape(lead + (-1, self.width))  # (..., M, W)
        g = jnp.broadcast_to(h.mean(axis=-2, keepdims=True), h.shape)
        cell = jnp.repeat(jnp.concatenate([h, g], axis=-1), self.per, axis=-2)  # (.., A, 2W)
        A = cell.shape[-2]
        d = jnp.broadcast_to(
            jax.nn.one_hot(jnp.arange(A) % self.per, self.per), lead + (A, self.per)
        )
        z = nn.relu(nn.Dense(self.width)(jnp.concatenate([cell, f, d], axis=-1)))
        beta = self.param("beta", nn.initializers.constant(self.beta0), ())
        logits = nn.Dense(1, kernel_init=nn.initializers.orthogonal(0.01))(z)[..., 0]
        logits = logits - beta * f[..., 4]
        v = jnp.concatenate([h.mean(axis=-2), h.max(axis=-2), f.mean(axis=-2)], axis=-1)
        v = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(nn.relu(nn.Dense(64)(v)))
        return logits, v[..., 0]


F = 6  # action features (`action_features`)


def action_features(spec: Spec, sensor: Sensor):
    """f(key, view, post, params) -> (A, F): per action
    0-3: the sums over its view of the posterior variance and mean, each also weighted
         by the Kalman gain var / (var + s_b) of a reading at band variance s_b (the
         share of a cell's uncertainty the reading would remove), each scaled by its
         largest magnitude over the actions;
    4:   NATS's score, the expected posterior error after the action for a Thompson
         sample drawn with `key` (model §4: the sensor model's draw, binarized, and the
         sensor's expected error, what NATS's decision minimizes), and
    5:   the same for the binarized posterior mean instead of a sample,
    both as (L - min) / (max - min) over the valid actions (0 best; 1 at invalid ones)."""
    from nats_jax.sensing import pyramid
    from nats_jax.world import N_BANDS

    view_sum = pyramid.view_sum(sensor.grid, sensor.table, N_BANDS)

    def score(bt, view: View, post, params):
        bt = sbl.binarize(bt, params.mu_s) if spec.binarize else bt
        s = sensor.belief_var(params)
        return sensor.expected_error(bt, post, view.stats, s, view.agent, view.pos, params)

    def rank(L, valid):
        lo = jnp.min(jnp.where(valid, L, jnp.inf))
        hi = jnp.max(jnp.where(valid, L, -jnp.inf))
        return jnp.where(valid, (L - lo) / jnp.maximum(hi - lo, 1e-12), 1.0)

    def f(key, view: View, post, params):
        mean, var = post[0], post[1]
        s = sensor.belief_var(params)
        gain = var[:, None] / (var[:, None] + s[None, :])
        ones = jnp.ones_like(gain)
        tabs = [var[:, None] * gain, mean[:, None] * gain, var[:, None] * ones]
        out = jnp.stack([view_sum(t) for t in tabs + [mean[:, None] * ones]], axis=-1)
        out = out / (jnp.max(jnp.abs(out), axis=0, keepdims=True) + 1e-12)
        valid = sensor.valid_actions(view.agent, view.pos, params)
        draw = sensor.model.draw(key, post, view.stats)
        nats_ts = rank(score(draw, view, post, params), valid)
        nats_mean = rank(score(mean, view, post, params), valid)
        return jnp.concatenate([out, nats_ts[:, None], nats_mean[:, None]], axis=-1)

    return f


class Config(NamedTuple):
    envs: int = 32  # parallel trials per update
    epochs: int = 4
    minibatches: int = 4
    lr: float = 6e-4  # at the start; linear to lr_end over the training time
    lr_end: float = 6e-5
    gamma: float = 0.95
    lam: float = 0.9
    clip: float = 0.2
    ent: float = 0.001
    vf: float = 0.5
    max_grad_norm: float = 0.5
    k: tuple = (1, 4)  # each training trial's k, uniform over k[0]..k[1]
    balance: str = "time"  # `train`: each shape the same wall time, or "updates": updates


DEFAULT = Config()


def make_inputs(spec: Spec, sensor: Sensor):
    """inputs(obs, params) -> ((image, action features), valid actions, policy key) of an
    Observation (`nats_jax.env`: the environment's in training, `observation`'s of a
    View in `nats-sim`): `make_image` with t the agent's decisions times J (what a View
    holds), the action features (`action_features`, its Thompson sample from the
    first half of obs.key) and the key of the policy's own draw (the second half)."""
    from nats_jax.env import make_image

    image, feats = make_image(spec, sensor), action_features(spec, sensor)

    def inputs(obs, params):
        k_ts, k_pi = jax.random.split(obs.key)
        t = jnp.minimum(obs.count * spec.J, spec.T)
        x = image(obs._replace(t=t.astype(obs.t.dtype))).astype(jnp.float32)
        view = View(stats=obs.stats, pos=obs.pos, agent=obs.agent, count=obs.count)
        f = feats(k_ts, view, obs.belief, params).astype(jnp.float32)
        return (x, f), obs.action_mask, k_pi

    return inputs


def masked(logits, valid):
    return jnp.where(valid, logits, -1e9)


def make_train(env, params, cfg: Config = DEFAULT):
    """(init(key) -> runner, update(runner, lr) -> (runner, metrics)), update jitted
    whole; runner (theta, opt, key) may come from another cell's init (the network
    reads any grid).

    A rollout is one whole trial per environment (T decisions, `step_env`: every trial
    of a cell lasts T decisions, so no reset is needed within it), each with its own k
    (`cfg.k`)."""
    net = Net(per=env.num_actions // env.spec.M)
    inputs = make_inputs(env.spec, env.sim.sensor)
    T = env.spec.T
    n = cfg.envs * T
    tx = optax.chain(
        optax.clip_by_global_norm(cfg.max_grad_norm),
        optax.inject_hyperparams(optax.adam)(learning_rate=cfg.lr, eps=1e-5),
    )

    def init(key):
        kn, kr = jax.random.split(key)
        obs, _ = jax.eval_shape(env.reset, kn, params)
        x = jax.eval_shape(lambda o: inputs(o, params)[0], obs)
        theta = net.init(kn, *(jnp.zeros(z.shape) for z in x))
        return theta, tx.init(theta), kr

    def rollout(theta, key):
        def one(k):
            kr, ks, kk = jax.random.split(k, 3)
            kt = jax.random.randint(kk, (), cfg.k[0], cfg.k[1] + 1)
            p = params._replace(k=kt.astype(params.k.dtype))
            obs, es = env.reset(kr, p)

            def body(c, key):
                obs, es = c
                x, valid, k_pi = inputs(obs, p)
                logits, v = net.apply(theta, *x)
                logits = masked(logits, valid)
                a = jax.random.categorical(k_pi, logits)
                logp = jax.nn.log_softmax(logits)[a]
                obs2, es2, r, done, _ = env.step_env(key, es, a, p)
                exact = (es2.mistakes == 0).astype(r.dtype) * (es2.loop.done > es.loop.done)
                return (obs2, es2), (x, valid, a, logp, v, r + exact, done, exact)

            _, out = jax.lax.scan(body, (obs, es), jax.random.split(ks, T))
            return out

        return jax.vmap(one)(jax.random.split(key, cfg.envs))

    def gae(v, r, done):
        def back(c, z):
            adv, nv = c
            v_t, r_t, d_t = z
            delta = r_t + cfg.gamma * nv * (1 - d_t) - v_t
            adv = delta + cfg.gamma * cfg.lam * (1 - d_t) * adv
            return (adv, v_t), adv

        z = (v.T, r.T, done.T.astype(v.dtype))  # time-major
        zero = jnp.zeros(v.shape[0], v.dtype)
        _, adv = jax.lax.scan(back, (zero, zero), z, reverse=True)
        return adv.T, adv.T + v

    def loss_fn(theta, b):
        x, valid, a, logp0, v0, adv, ret = b
        logits, v = net.apply(theta, *x)
        logits = masked(logits, valid)
        lp = jax.nn.log_softmax(logits)
        logp = jnp.take_along_axis(lp, a[:, None], axis=-1)[:, 0]
        ratio = jnp.exp(logp - logp0)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - cfg.clip, 1 + cfg.clip) * adv).mean()
        vc = v0 + jnp.clip(v - v0, -cfg.clip, cfg.clip)
        vl = 0.5 * jnp.maximum((v - ret) ** 2, (vc - ret) ** 2).mean()
        p = jnp.exp(lp)
        ent = -jnp.sum(jnp.where(valid, p * lp, 0.0), axis=-1).mean()
        return pg + cfg.vf * vl - cfg.ent * ent, (pg, vl, ent)

    @jax.jit
    def update(runner, lr):
        theta, opt, key = runner
        opt[1].hyperparams["learning_rate"] = jnp.asarray(lr, jnp.float32)
        key, kr, ke = jax.random.split(key, 3)
        x, valid, a, logp, v, r, done, exact = rollout(theta, kr)
        adv, ret = gae(v, r, done)
        flat = jax.tree.map(lambda z: z.reshape((n,) + z.shape[2:]), (x, valid, a, logp, v))
        batch = (*flat, adv.reshape(n), ret.reshape(n))

        def epoch(c, k):
            theta, opt = c
            perm = jax.random.permutation(k, n).reshape(cfg.minibatches, -1)

            def mb(c, idx):
                theta, opt = c
                b = jax.tree.map(lambda z: z[idx], batch)
                (loss, aux), g = jax.value_and_grad(loss_fn, has_aux=True)(theta, b)
                upd, opt = tx.update(g, opt, theta)
                return (optax.apply_updates(theta, upd), opt), (loss, *aux)

            return jax.lax.scan(mb, (theta, opt), perm)

        (theta, opt), (loss, pg, vl, ent) = jax.lax.scan(
            epoch, (theta, opt), jax.random.split(ke, cfg.epochs)
        )
        metrics = {
            "loss": loss.mean(),
            "entropy": ent.mean(),
            "value_loss": vl.mean(),
            "episode_return": r.sum(axis=1).mean(),
            # the rollout's area under the full-recovery curve (exact after a measurement)
            "area": exact.sum(axis=1).mean() / T,
            "beta": theta["params"]["beta"],
        }
        return (theta, opt, key), metrics

    return init, update


# Training cells (grid side n, J, T); each trial's k is drawn from Config.k.
CELLS = tuple((n, J, T) for n, T in ((8, 40), (10, 60), (12, 90)) for J in (2, 3, 4))
BASE = ["noise.model=one_sided", "noise.sigma2=0.005", "policy=rnd"]


def train(minutes: float, seed: int = 0, cfg: Config = DEFAULT, cells=CELLS, log=print, out=None):
    """Trains for `minutes` of wall time (compiling included) over `cells`, one update
    at a time: each cell in turn (cfg.balance "updates") or the cell that has had the
    least wall time so far ("time": a cheap cell gets more updates); the learning rate
    linear in the time spent. Returns (theta, curve). out: a path the parameters are
    saved to every 100 updates (`save`)."""
    import nats_jax

    updates = []
    for n, J, T in cells:
        run = nats_jax.compose(BASE + [f"grid.n1={n}", f"grid.n2={n}", f"J={J}", f"T={T}"])
        env = nats_jax.make_env(run.spec, run.params)
        updates.append((f"{n}x{n} J={J}", make_train(env, run.params, cfg)))
    runner = updates[0][1][0](jax.random.PRNGKey(seed))
    t0 = time.perf_counter()
    curve, i, used = [], 0, [0.0] * len(updates)
    while (spent := time.perf_counter() - t0) < 60 * minutes:
        j = i % len(updates) if cfg.balance == "updates" else int(np.argmin(used))
        name, (_, update) = updates[j]
        lr = cfg.lr + (cfg.lr_end - cfg.lr) * spent / (60 * minutes)
        runner, m = update(runner, lr)
        m = {k: float(v) for k, v in m.items()}  # waits for the update
        used[j] += time.perf_counter() - t0 - spent
        i += 1
        m.update(
            update=i, cell=name, trials=i * cfg.envs, seconds=round(time.perf_counter() - t0, 1)
        )
        curve.append(m)
        if i <= len(updates) or i % 20 == 0:
            log(json.dumps(m), flush=True)
        if out and i % 100 == 0:
            save(out, runner[0], cells, cfg)
    return runner[0], curve


def save(path: str, theta, cells=CELLS, cfg: Config = DEFAULT):
    """Writes the network's parameters with the cells it was trained on."""
    saved = {
        "cells": [list(c) for c in cells],
        "k": list(cfg.k),
        "theta": serialization.to_state_dict(theta),
    }
    with open(path, "wb") as f:
        f.write(serialization.msgpack_serialize(saved))


def load(path: str, spec: Spec, template):
    """The parameters `save` wrote to `path`, checked against this run: ValueError (one
    line naming the file) where this run's grid is outside the grids they were trained
    on (unless $PPO_SEARCH_ANY_GRID=1: the network reads any grid, but nothing says how
    well off its training range), are not this network's (`template`: its parameters'
    shapes), or hold a value that is not finite (a network that outputs NaN would pick
    action 0 every time)."""
    with open(path, "rb") as f:
        saved = serialization.msgpack_restore(f.read())
    if not (isinstance(saved, dict) and set(saved) == {"cells", "k", "theta"}):
        raise ValueError(f"{path}: no training cells recorded (not written by ppo_search.save)")
    sides = sorted({int(c[0]) for c in saved["cells"]})
    if os.environ.get("PPO_SEARCH_ANY_GRID", "0") != "1" and not (
        spec.n1 == spec.n2 and sides[0] <= spec.n1 <= sides[-1]
    ):
        raise ValueError(
            f"{path}: trained on square grids of side {sides[0]} to {sides[-1]}, not this "
            f"run's {spec.n1} x {spec.n2} (PPO_SEARCH_ANY_GRID=1 runs it anyway)"
        )
    want = jax.tree_util.tree_flatten_with_path(serialization.to_state_dict(template))[0]
    got = jax.tree_util.tree_flatten_with_path(saved["theta"])[0]
    if [k for k, _ in got] != [k for k, _ in want]:
        raise ValueError(f"{path}: the parameters of another network than ppo_search.Net")
    for (k, a), (_, b) in zip(got, want):
        a = np.asarray(a)
        if a.shape != b.shape:
            raise ValueError(
                f"{path}: parameter {jax.tree_util.keystr(k)} has shape {a.shape}, "
                f"this network's {b.shape} (another action table?)"
            )
        if not np.isfinite(a).all():
            raise ValueError(
                f"{path}: parameter {jax.tree_util.keystr(k)} holds "
                f"{int((~np.isfinite(a)).sum())} values that are not finite (NaN or inf)"
            )
    return serialization.from_state_dict(template, saved["theta"])


def make(spec: Spec, sensor: Sensor) -> Policy:
    """The trained policy: a draw from its action probabilities (as trained), or with
    $PPO_SEARCH_GREEDY=1 the most probable valid action."""
    from nats_jax.env import observation

    path = os.environ.get("PPO_SEARCH_PARAMS", PARAMS)
    A = int(sensor.table.any_valid.shape[0])
    net = Net(per=A // spec.M)
    x = (jnp.zeros((spec.n2, spec.n1, 4 + A // spec.M)), jnp.zeros((A, F)))
    theta = load(path, spec, net.init(jax.random.PRNGKey(0), *x))
    observe, inputs = observation(spec, sensor), make_inputs(spec, sensor)
    model = sensor.model

    def decide(key, view: View, post, params: Params):
        obs = observe(view, post, params, 0, key=key, belief=post)  # t: `make_inputs`'s
        x, valid, k_pi = inputs(obs, params)
        logits = masked(net.apply(theta, *x)[0], valid)
        if GREEDY:
            return jnp.argmax(logits).astype(jnp.int32)
        return jax.random.categorical(k_pi, logits).astype(jnp.int32)

    def estimate(post, params: Params):
        return sbl.support_estimate(model.mean(post))

    return policy(
        sensor.table, model.posterior, decide, estimate, sensor.belief_var, sensor=sensor,
        needs="cells", label="PPO", color="tab:olive",
    )  # fmt: skip


def _results(d: str) -> str:
    """The results.npz of a nats-sim run's folder (a run's, or a one-job multirun's)."""
    import glob

    found = glob.glob(os.path.join(d, "**", "results.npz"), recursive=True)
    if len(found) != 1:
        raise SystemExit(f"{d}: {len(found)} results.npz files, not 1 (one nats-sim run)")
    return found[0]


def report(runs: dict, curve_path: str, out: str):
    """The learning curve and the evaluated full-recovery curves (`runs`: label ->
    nats-sim output folder) in one PNG; returns {label: area under the mean curve}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(curve_path) as f:
        curve = json.load(f)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for name in dict.fromkeys(c.get("cell", "") for c in curve):
        mine = [c for c in curve if c.get("cell", "") == name]
        sec = np.array([c["seconds"] for c in mine]) / 60
        y = np.array([c.get("area", np.nan) for c in mine])
        w = max(len(y) // 10, 1)
        a.plot(sec[w - 1 :], np.convolve(y, np.ones(w) / w, mode="valid"), label=name, lw=1)
    a.set(xlabel="training wall time (min)", ylabel="training area (running mean, k 1..4)")
    a.legend(fontsize=7, ncol=3, loc="lower right")
    areas = {}
    for label, d in runs.items():
        z = np.load(_results(d))
        m, se = z["full_mean"], z["full_se"]
        t = np.arange(1, m.size + 1)
        areas[label] = float(m.mean())
        b.plot(t, m, label=f"{label} (area {m.mean():.3f})")
        b.fill_between(t, m - se, m + se, alpha=0.2)
    b.set(xlabel="measurements", ylabel="mean full recovery", ylim=(0, 1.02))
    b.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return areas


def why(runs: dict, cell: list[str]) -> list[dict]:
    """Where policies differ on one cell (`runs`: label -> nats-sim output folder, the
    cell's overrides `cell`): per policy, mean (se over trials) measurements to the
    first detection (a true target inside the estimate; T where never) and to full
    recovery (`metrics.restricted_time`), and the duplicate views between agents: the
    share of a measurement's cells that the other agents' latest views (before it, in
    completion order) had already covered."""
    import nats_jax
    from nats_jax import metrics

    run = nats_jax.compose(cell + ["policy=rnd"])
    table = nats_jax.make(run.spec, run.params).sensor.table
    M = run.spec.M
    view = np.zeros((table.cells.shape[0], M + 1), bool)
    np.put_along_axis(view, np.where(table.valid, table.cells, M), True, axis=1)
    view = view[:, :M]
    rows = []
    for label, d in runs.items():
        z = np.load(_results(d))
        full, found, agent, action = z["full_recovery"], z["found"], z["agent"], z["action"]
        n, T = full.shape
        det = np.where((found >= 1).any(axis=1), np.argmax(found >= 1, axis=1) + 1, T)
        rec = metrics.restricted_time(full)
        share = np.full((n, T), np.nan)
        for i in range(n):
            latest = {}
            for t in range(T):
                a, j = int(action[i, t]), int(agent[i, t])
                if a < 0:
                    continue
                others = [v for q, v in latest.items() if q != j]
                if others:
                    seen = np.any([view[b] for b in others], axis=0)
                    share[i, t] = (view[a] & seen).sum() / max(view[a].sum(), 1)
                latest[j] = a
        per_trial = np.nanmean(share, axis=1)
        row = {"policy": label}
        for name, x in (("first_detection", det), ("full_recovery", rec), ("duplicate", per_trial)):
            x = np.asarray(x, float)
            row[name] = float(x.mean())
            row[name + "_se"] = float(x.std(ddof=1) / np.sqrt(n))
        rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=50.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lr", type=float, default=DEFAULT.lr, help="the starting learning rate")
    ap.add_argument("--balance", choices=("updates", "time"), default=DEFAULT.balance)
    ap.add_argument("--out", default=PARAMS)
    ap.add_argument("--curve", default=CURVE)
    ap.add_argument(
        "--report",
        nargs="+",
        metavar="LABEL=DIR",
        help="no training: the PNG (--png) of the learning curve and nats-sim's runs",
    )
    ap.add_argument("--png", default="learned.png")
    ap.add_argument(
        "--why",
        nargs="+",
        metavar="LABEL=DIR",
        help="no training: measurements to the first detection and to full recovery, and "
        "duplicate views, per nats-sim run of one cell (--cell)",
    )
    ap.add_argument("--cell", nargs="*", default=[], help="the --why runs' cell overrides")
    args = ap.parse_args(argv)
    if args.why:
        for row in why(dict(r.split("=", 1) for r in args.why), args.cell):
            print(json.dumps(row))
        return
    if args.report:
        runs = dict(r.split("=", 1) for r in args.report)
        print(json.dumps(report(runs, args.curve, args.png)))
        return
    cfg = DEFAULT._replace(lr=args.lr, lr_end=args.lr / 10, balance=args.balance)
    theta, curve = train(args.minutes, args.seed, cfg, out=args.out)
    save(args.out, theta)
    keep = ("area", "beta", "entropy", "episode_return", "update", "cell", "seconds")
    curve = [{k: round(m[k], 4) if isinstance(m[k], float) else m[k] for k in keep} for m in curve]
    with open(args.curve, "w") as f:
        json.dump(curve, f, separators=(",", ":"))
    print(f"{len(curve)} updates; parameters in {args.out}, curve in {args.curve}")


if __name__ == "__main__":
    sys.exit(main())
