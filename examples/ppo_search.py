"""A learned search policy: PPO on nats_jax's environment (model §14), then evaluated
through `nats-sim` as a user policy.

Train (PureJaxRL's structure: vmapped environments, one jitted update of rollout, GAE
and minibatch epochs; optax, a flax network), then evaluate beside the built-ins:

    .venv/bin/python examples/ppo_search.py --minutes 15         # writes PARAMS, CURVE
    PYTHONPATH=examples nats-sim policy=ppo_search grid.n1=8 grid.n2=8 k=2 J=2 T=40 \\
        trials=500

One network is shared by all agents: it reads the deciding agent's observation as
`SearchEnv.image` (n2, n1, C) plus four view-summed posterior features per action
(`action_features`) and scores every action with one small MLP shared by the actions
(`Net`: action 4 c + d is direction d at cell c, the table's order), invalid actions
masked, and a value head on the pooled features.
The image's t channel is the agent's own decisions times J over T (what a `View`
holds, so the policy reads the same image in `nats-sim`, where it decides from the
View). Reward: the environment's (the decrease in misclassified cells) plus 1 for
every measurement after which the estimate is exact, whose sum is T times the area
under the trial's full-recovery curve, what the evaluation compares.

As a policy module (`make(spec, sensor)`), it loads the parameters from
$PPO_SEARCH_PARAMS (default: PARAMS beside this file), saved with the grid they were
trained on (`save`), and refuses in one line a file of another network, another grid
or with a value that is not finite (`load`); the belief and estimate are SBL's, as
rnd's and nats's.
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
CELL = ["grid.n1=8", "grid.n2=8", "k=2", "J=2", "T=40", "noise.model=one_sided"]
CELL += ["noise.sigma2=0.005"]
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
    features, scored by a small per-action MLP (the same weights for every action)."""

    per: int = 4
    width: int = 32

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
        logits = nn.Dense(1, kernel_init=nn.initializers.orthogonal(0.01))(z)[..., 0]
        v = jnp.concatenate([h.mean(axis=-2), h.max(axis=-2), f.mean(axis=-2)], axis=-1)
        v = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(nn.relu(nn.Dense(64)(v)))
        return logits, v[..., 0]


def action_features(sensor: Sensor):
    """f(mean, var, params) -> (A, 4): per action the sums over its view of the
    posterior variance and mean, each also weighted by the Kalman gain var / (var + s_b)
    of a reading at band variance s_b (the share of a cell's uncertainty the reading
    would remove), each feature scaled by its largest magnitude over the actions."""
    from nats_jax.sensing import pyramid
    from nats_jax.world import N_BANDS

    view_sum = pyramid.view_sum(sensor.grid, sensor.table, N_BANDS)

    def f(mean, var, params):
        s = sensor.belief_var(params)
        gain = var[:, None] / (var[:, None] + s[None, :])
        ones = jnp.ones_like(gain)
        tabs = [
            var[:, None] * gain,
            mean[:, None] * gain,
            var[:, None] * ones,
            mean[:, None] * ones,
        ]
        out = jnp.stack([view_sum(t) for t in tabs], axis=-1)
        return out / (jnp.max(jnp.abs(out), axis=0, keepdims=True) + 1e-12)

    return f


class Config(NamedTuple):
    envs: int = 32  # parallel trials per update
    epochs: int = 4
    minibatches: int = 4
    lr: float = 1e-3
    gamma: float = 0.95
    lam: float = 0.9
    clip: float = 0.2
    ent: float = 0.003
    vf: float = 0.5
    max_grad_norm: float = 0.5


DEFAULT = Config()


def inputs_of(env, feats, obs, params):
    """The network's input: `env.image` with t = the agent's decisions times J, and the
    action features (`action_features`)."""
    t = jnp.minimum(obs.count * env.spec.J, env.spec.T)
    x = env.image(obs._replace(t=t.astype(obs.t.dtype)))
    return x.astype(jnp.float32), feats(obs.mean, obs.var, params).astype(jnp.float32)


def masked(logits, valid):
    return jnp.where(valid, logits, -1e9)


def make_train(env, params, cfg: Config = DEFAULT):
    """(init(key) -> runner, update(runner) -> (runner, metrics)), update jitted whole.

    A rollout is one whole trial per environment (T decisions, `step_env`: every trial
    of a cell lasts T decisions, so no reset is needed within it)."""
    net = Net(per=env.num_actions // env.spec.M)
    feats = action_features(env.sim.sensor)
    T = env.spec.T
    n = cfg.envs * T
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.lr, eps=1e-5))

    def init(key):
        kn, kr = jax.random.split(key)
        obs, _ = jax.eval_shape(env.reset, kn, params)
        x = jax.eval_shape(lambda o: inputs_of(env, feats, o, params), obs)
        theta = net.init(kn, *(jnp.zeros(z.shape) for z in x))
        return theta, tx.init(theta), kr

    def rollout(theta, key):
        def one(k):
            kr, ks = jax.random.split(k)
            obs, es = env.reset(kr, params)

            def body(c, kk):
                obs, es = c
                x = inputs_of(env, feats, obs, params)
                logits, v = net.apply(theta, *x)
                logits = masked(logits, obs.action_mask)
                a = jax.random.categorical(kk, logits)
                logp = jax.nn.log_softmax(logits)[a]
                obs2, es2, r, done, _ = env.step_env(kk, es, a, params)
                r = r + (es2.mistakes == 0).astype(r.dtype) * (es2.loop.done > es.loop.done)
                return (obs2, es2), (x, obs.action_mask, a, logp, v, r, done)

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
    def update(runner):
        theta, opt, key = runner
        key, kr, ke = jax.random.split(key, 3)
        x, valid, a, logp, v, r, done = rollout(theta, kr)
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
        # the rollout's episodes: their return and area under the full-recovery curve
        metrics = {
            "loss": loss.mean(),
            "entropy": ent.mean(),
            "value_loss": vl.mean(),
            "episode_return": r.sum(axis=1).mean(),
        }
        return (theta, opt, key), metrics

    return init, update


def train(minutes: float, seed: int = 0, cfg: Config = DEFAULT, log=print):
    """Trains for `minutes` of wall time (compile included) on CELL; returns (theta,
    curve, spec)."""
    import nats_jax

    run = nats_jax.compose(CELL + ["policy=rnd"])
    env = nats_jax.make_env(run.spec, run.params)
    params = run.params
    init, update = make_train(env, params, cfg)
    runner = init(jax.random.PRNGKey(seed))
    t0 = time.perf_counter()
    curve = []
    i = 0
    while time.perf_counter() - t0 < 60 * minutes:
        runner, m = update(runner)
        m = {k: float(v) for k, v in m.items()}
        i += 1
        m.update(update=i, trials=i * cfg.envs, seconds=round(time.perf_counter() - t0, 1))
        curve.append(m)
        if i % 10 == 0 or i == 1:
            log(json.dumps(m), flush=True)
    return runner[0], curve, run.spec


def _features(spec: Spec, sensor: Sensor):
    """f(view, post, params) -> the network's inputs and the valid actions, as
    `inputs_of` makes them from the environment's Observation (`nats_jax.env.observation`
    builds it from the View, t the agent's decisions times J)."""
    from nats_jax.env import make_image, observation

    observe, image = observation(spec, sensor), make_image(spec, sensor)
    feats = action_features(sensor)

    def features(view: View, post, params):
        t = jnp.minimum(view.count * spec.J, spec.T)
        obs = observe(view, post, params, t)
        x = (image(obs).astype(jnp.float32), feats(obs.mean, obs.var, params).astype(jnp.float32))
        return x, obs.action_mask

    return features


def save(path: str, theta, spec: Spec):
    """Writes the network's parameters with the grid they were trained on."""
    saved = {"grid": [spec.n1, spec.n2], "theta": serialization.to_state_dict(theta)}
    with open(path, "wb") as f:
        f.write(serialization.msgpack_serialize(saved))


def load(path: str, spec: Spec, template):
    """The parameters `save` wrote to `path`, checked against this run: ValueError (one
    line naming the file) where they were trained on another grid, are not this
    network's (`template`: its parameters' shapes), or hold a value that is not finite
    (a network that outputs NaN would pick action 0 every time)."""
    with open(path, "rb") as f:
        saved = serialization.msgpack_restore(f.read())
    if not (isinstance(saved, dict) and set(saved) == {"grid", "theta"}):
        raise ValueError(f"{path}: no training grid recorded (not written by ppo_search.save)")
    grid = tuple(int(g) for g in saved["grid"])
    if grid != (spec.n1, spec.n2):
        raise ValueError(
            f"{path}: trained on the grid {grid[0]} x {grid[1]}, not this run's "
            f"{spec.n1} x {spec.n2} (run it with grid.n1={grid[0]} grid.n2={grid[1]})"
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
    path = os.environ.get("PPO_SEARCH_PARAMS", PARAMS)
    A = int(sensor.table.any_valid.shape[0])
    net = Net(per=A // spec.M)
    x = (jnp.zeros((spec.n2, spec.n1, 4 + A // spec.M)), jnp.zeros((A, 4)))
    theta = load(path, spec, net.init(jax.random.PRNGKey(0), *x))
    features = _features(spec, sensor)
    model = sensor.model

    def decide(key, view: View, post, params: Params):
        x, valid = features(view, post, params)
        logits, _ = net.apply(theta, *x)
        if GREEDY:
            return jnp.argmax(masked(logits, valid)).astype(jnp.int32)
        return jax.random.categorical(key, masked(logits, valid)).astype(jnp.int32)

    def estimate(post, params: Params):
        return sbl.support_estimate(model.mean(post))

    return policy(
        sensor.table, model.posterior, decide, estimate, sensor.belief_var, sensor=sensor,
        needs="cells", label="PPO", color="tab:olive",
    )  # fmt: skip


def report(runs: dict, curve_path: str, out: str):
    """The learning curve and the evaluated full-recovery curves (`runs`: label ->
    nats-sim output folder) in one PNG; returns {label: area under the mean curve}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(curve_path) as f:
        curve = json.load(f)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    sec = np.array([c["seconds"] for c in curve]) / 60
    ret = np.array([c["episode_return"] for c in curve])
    w = max(len(ret) // 50, 1)
    a.plot(sec, ret, color="0.8", lw=0.8)
    a.plot(sec[w - 1 :], np.convolve(ret, np.ones(w) / w, mode="valid"), color="tab:olive")
    a.set(xlabel="training wall time (min)", ylabel="mean episode return (training)")
    areas = {}
    for label, d in runs.items():
        z = np.load(os.path.join(d, "results.npz"))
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=PARAMS)
    ap.add_argument("--curve", default=CURVE)
    ap.add_argument(
        "--report",
        nargs="+",
        metavar="LABEL=DIR",
        help="no training: the PNG (--png) of the learning curve and nats-sim's runs",
    )
    ap.add_argument("--png", default="learned.png")
    args = ap.parse_args(argv)
    if args.report:
        runs = dict(r.split("=", 1) for r in args.report)
        print(json.dumps(report(runs, args.curve, args.png)))
        return
    theta, curve, spec = train(args.minutes, args.seed)
    save(args.out, theta, spec)
    with open(args.curve, "w") as f:
        json.dump(curve, f)
    print(f"{len(curve)} updates; parameters in {args.out}, curve in {args.curve}")


if __name__ == "__main__":
    sys.exit(main())
