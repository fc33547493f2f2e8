"""Recovery metrics over trials (model §8)."""

from __future__ import annotations

import numpy as np


def mean_se(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error over trials (axis 0) of a (trials, T) array."""
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    se = x.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(x.shape[1:])
    return x.mean(axis=0), se


Z95 = 1.959963984540054  # two-sided 95% normal quantile


def paired_difference(a: np.ndarray, b: np.ndarray) -> dict:
    """Mean of the per-trial differences a - b over trials (axis 0) with its standard
    error sd(a - b) / sqrt(n) and a 95% normal interval: for trials paired by design
    (trial i of both sees the same world), tighter than two independent bands where the
    two outcomes correlate across trials (var(a - b) = var a + var b - 2 cov(a, b)).
    Also the unpaired standard error sqrt(se_a^2 + se_b^2) of the same difference."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    mean, se = mean_se(a - b)
    unpaired = np.sqrt(mean_se(a)[1] ** 2 + mean_se(b)[1] ** 2)
    return {
        "diff": mean,
        "se": se,
        "lo": mean - Z95 * se,
        "hi": mean + Z95 * se,
        "unpaired_se": unpaired,
        "n": a.shape[0],
    }


def restricted_time(full: np.ndarray) -> np.ndarray:
    """Per trial (trials,): the first T (1-based) with full recovery, or T_max where a
    trial never recovers (a lower bound there: the time restricted to T_max)."""
    full = np.asarray(full, bool)
    return np.where(full.any(axis=1), np.argmax(full, axis=1) + 1, full.shape[1])


def first_above(curve: np.ndarray, thr: float) -> int | None:
    """First t (1-based measurement count) with curve[t-1] > thr, or None."""
    idx = np.flatnonzero(np.asarray(curve) > thr)
    return int(idx[0]) + 1 if idx.size else None


def crossing(mean: np.ndarray, se: np.ndarray, thr: float, J: int) -> dict:
    """Time to mean full recovery > thr, as measurements T and as time T/J, from a
    mean curve and its standard error (T,).

    The standard-error band is where the band edges cross: `T_early` uses mean + se,
    `T_late` mean - se (None where never crossed).
    """
    t, lo, hi = first_above(mean, thr), first_above(mean + se, thr), first_above(mean - se, thr)
    per = lambda v: None if v is None else v / J  # noqa: E731
    return {
        "threshold": thr,
        "T": t,
        "T_early": lo,
        "T_late": hi,
        "time": per(t),
        "time_early": per(lo),
        "time_late": per(hi),
    }


def time_to_threshold(full: np.ndarray, thr: float, J: int) -> dict:
    """`crossing` of the mean full-recovery curve of a (trials, T) array."""
    return crossing(*mean_se(full), thr, J)


def travel_until_recovery(full: np.ndarray, travel: np.ndarray) -> dict:
    """Metres travelled per agent until the first full recovery (model §8).

    full (trials, T) bool, travel (trials, T, J) cumulative metres per agent. Per trial,
    the mean over agents at the first t with full recovery; trials never recovered are
    left out and counted. Returns mean, standard error, found and trials.
    """
    full = np.asarray(full, bool)
    hit = full.any(axis=1)
    first = np.argmax(full, axis=1)
    per_trial = np.asarray(travel)[np.arange(full.shape[0]), first].mean(axis=-1)[hit]
    n = int(hit.sum())
    return {
        "mean": float(per_trial.mean()) if n else None,
        "se": float(per_trial.std(ddof=1) / np.sqrt(n)) if n > 1 else None,
        "found": n,
        "trials": int(full.shape[0]),
    }


def found_by_budget(
    found: np.ndarray, travel: np.ndarray, budgets
) -> tuple[np.ndarray, np.ndarray]:
    """Targets located within a travel budget: mean and SE over trials (B,).

    found (trials, T) true targets inside the estimate after each measurement, travel
    (trials, T, J) cumulative metres per agent. For budget b, a trial counts the targets
    found at its last measurement whose mean travel per agent is at most b (0 before any).
    """
    found = np.asarray(found, float)
    per_agent = np.asarray(travel, float).mean(axis=-1)  # (trials, T)
    rows = np.arange(found.shape[0])[:, None]
    n_within = (per_agent[:, :, None] <= np.asarray(budgets, float)).sum(axis=1)  # travel
    # is cumulative, so the measurements within a budget are a prefix of length n_within.
    out = np.where(n_within > 0, found[rows, np.maximum(n_within - 1, 0)], 0.0)
    return mean_se(out)


def exposure(per_measurement: np.ndarray) -> dict:
    """model §13's exposure of a trial, the sum over its completed measurements of the
    risk of the position taken under the true targets (per_measurement (trials, T), 0
    for the empty events after a mission's end): mean and standard error over trials."""
    per_trial = np.asarray(per_measurement, float).sum(axis=-1)
    n = per_trial.shape[0]
    se = float(per_trial.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    return {"mean": float(per_trial.mean()) if n else 0.0, "se": se}
