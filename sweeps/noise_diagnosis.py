"""Why model §8's estimate fails under one-sided noise: per sigma2, the mean
reading of empty cells per band against E|n| = sqrt(2 s / pi), the SBL threshold
max(mu)/2 against the highest empty cell's mu, and whether the failed estimates at
T hold false alarms or misses (and how the falsely declared cells were read); then the
llr estimate of the same data, and without its clip terms or with a prior of 1/2.

    .venv/bin/python sweeps/noise_diagnosis.py [--policy nats] [--model one_sided]
        [--trials 200] [--T 256] [--sigma2 0.005 0.01 0.02 0.03 0.05 0.1 0.2]

The paper cell (16 x 16, k = 5, J = 4, bands (1, 4, 9)), the same seeds as
experiment=noise_robustness; the history of every trial is kept to split readings by
band.
"""

from __future__ import annotations

import argparse
import functools

import jax
import numpy as np

import nats_jax
from nats_jax import llr, sbl
from nats_jax.simulate import make


@functools.lru_cache
def rollouts(spec: nats_jax.Spec):
    """The environment of `spec` (history kept) and its jitted rollout over trials,
    compiled once for every sigma2 (a traced number)."""
    env = make(spec, nats_jax.make_params(), keep_history=True)
    return env, jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))


def diagnose(policy: str, model: str, sigma2: float, trials: int, T: int) -> dict:
    spec = nats_jax.Spec(T=T, policy=policy, one_sided=model == "one_sided", estimate="llr")
    params = nats_jax.make_params(k=5, sigma2=sigma2)
    env, rollout = rollouts(spec)
    s, rec = rollout(nats_jax.trial_keys(0, trials), params)
    beta = np.asarray(s.beta) > 0
    w, cells = np.asarray(s.w), np.asarray(s.cells)
    y = np.asarray(s.wy) / np.where(w > 0, w, 1.0)
    target = np.take_along_axis(np.pad(beta, ((0, 0), (0, 1))), cells.reshape(trials, -1), 1)
    target = target.reshape(cells.shape)
    band = np.asarray(env.policy.table.band)[np.asarray(rec.action)]  # (trials, T, Q)
    read = w > 0
    mu = np.asarray(sbl.posterior_diag(s.prec, s.hy, em_iters=spec.em_iters)[0])
    est = np.asarray(sbl.support_estimate(mu))
    fp, fn = est & ~beta, ~est & beta
    failed = ~np.all(est == beta, axis=1)
    lo = np.asarray(llr.log_odds(s.prec, s.hy, s.clip, params.mu_s, spec.M))
    no_clip = lo - np.asarray(s.clip)
    prior = np.log(spec.M - 1.0)
    # readings of falsely declared cells, by band
    false_cell = np.take_along_axis(np.pad(fp, ((0, 0), (0, 1))), cells.reshape(trials, -1), 1)
    false_cell = false_cell.reshape(cells.shape) & read
    out = {
        "recovered": 1 - failed.mean(),
        "llr": np.all((lo > 0) == beta, axis=1).mean(),
        "llr_no_clip": np.all((no_clip > 0) == beta, axis=1).mean(),
        "llr_flat": np.all((lo + prior > 0) == beta, axis=1).mean(),
        "clipped": (np.asarray(s.clip) < 0)[~beta].mean(),
        "fp": fp[failed].sum() / max(failed.sum(), 1),
        "fn": fn[failed].sum() / max(failed.sum(), 1),
        "threshold": (mu.max(1) / 2).mean(),
        "empty_mu_max": np.where(beta, -np.inf, mu).max(1).mean(),
        "false_reads": false_cell.sum() / max(fp.sum(), 1),
        "false_far": (false_cell & (band == 2)).sum() / max(false_cell.sum(), 1),
        "all_far": (read & ~target & (band == 2)).sum() / (read & ~target).sum(),
    }
    for b, s_b in enumerate(np.asarray(params.band_var)):
        e = read & ~target & (band == b)
        out[f"bias{b}"] = (y[e].mean(), np.sqrt(2 * s_b / np.pi), (y[e] >= 1.0).mean())
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="nats")
    ap.add_argument("--model", default="one_sided", choices=("one_sided", "gaussian"))
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--T", type=int, default=256)
    ap.add_argument(
        "--sigma2", type=float, nargs="+", default=[0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2]
    )
    args = ap.parse_args()
    print(
        f"{args.policy}, {args.model} noise, {args.trials} trials, model §8 estimate at "
        f"T = {args.T}; empty cells' mean reading (E|n|) [fraction at 1] per band"
    )
    print(
        "| sigma2 | band 0 | band 1 | band 2 | max(mu)/2 | top empty mu | recovered "
        "| false alarms / misses per failed trial | readings of a false alarm (far band) "
        "| far-band share of all empty readings | llr estimate: recovered "
        "(no clip terms, prior 1/2) | empty cells read at mu_s |"
    )
    print("| --- " * 12 + "|")
    for s2 in args.sigma2:
        d = diagnose(args.policy, args.model, s2, args.trials, args.T)
        bands = " | ".join(
            f"{m:.3f} ({e:.3f}) [{c:.3f}]" for m, e, c in (d[f"bias{b}"] for b in range(3))
        )
        print(
            f"| {s2:g} | {bands} | {d['threshold']:.3f} | {d['empty_mu_max']:.3f} | "
            f"{d['recovered']:.2f} | {d['fp']:.2f} / {d['fn']:.2f} | "
            f"{d['false_reads']:.1f} ({d['false_far']:.2f}) | {d['all_far']:.2f} | "
            f"{d['llr']:.2f} ({d['llr_no_clip']:.2f}, {d['llr_flat']:.2f}) | {d['clipped']:.2f} |"
        )


if __name__ == "__main__":
    main()
