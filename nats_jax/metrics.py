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


def paired_area(full_a, full_b, n_boot: int = 1000, seed: int = 0) -> dict:
    """The area under the mean full-recovery curve (its mean over T) of a and of b, trials
    paired (trial i of both sees the same world): the difference a - b of the areas,
    the standard error of the mean per-trial area difference (sd / sqrt(n)) and a paired
    bootstrap's (the same resampled trials for both; `n_boot` resamples)."""
    area_a = np.asarray(full_a, float).mean(axis=1)
    area_b = np.asarray(full_b, float).mean(axis=1)
    p = paired_difference(area_a[:, None], area_b[:, None])
    d, n = area_a - area_b, area_a.shape[0]
    idx = np.random.default_rng(seed).integers(0, n, (n_boot, n))
    boot = d[idx].mean(axis=1)
    return {
        "area_a": float(area_a.mean()),
        "area_b": float(area_b.mean()),
        "area_diff": float(p["diff"][0]),
        "area_se": float(p["se"][0]),
        "area_boot_se": float(boot.std(ddof=1)) if n > 1 else 0.0,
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


# ---------------------------------------------------------------- moving targets (model §16)


def _assignment_cost(C: np.ndarray) -> float:
    """Least total cost of matching every row of C (n, m), n <= m, to a distinct
    column: the Hungarian algorithm with potentials (Kuhn-Munkres, O(n^2 m))."""
    n, m = C.shape
    u, v = np.zeros(n + 1), np.zeros(m + 1)
    p = np.zeros(m + 1, dtype=int)  # p[j]: the row matched to column j (0: none)
    way = np.zeros(m + 1, dtype=int)
    for i in range(1, n + 1):
        p[0], j0 = i, 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = p[j0]
            cur = C[i0 - 1] - u[i0] - v[1:]
            free = ~used[1:]
            better = free & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            cand = np.where(free, minv[1:], np.inf)
            j1 = int(np.argmin(cand)) + 1
            delta = cand[j1 - 1]
            u[p[used]] += delta
            v[used] -= delta
            minv[1:][free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    cols = np.flatnonzero(p[1:]) + 1
    return float(C[p[cols] - 1, cols - 1].sum())


def ospa(X: np.ndarray, Y: np.ndarray, cutoff: float) -> float:
    """OSPA of order 1 with cutoff c between point sets X (m, 2) and Y (n, 2) (model
    §16): with m <= n, (min over matchings of sum min(d, c) + c (n - m)) / n, d the
    Euclidean distance; 0 for two empty sets, c when one is empty."""
    X, Y = np.asarray(X, float).reshape(-1, 2), np.asarray(Y, float).reshape(-1, 2)
    if len(X) > len(Y):
        X, Y = Y, X
    m, n = len(X), len(Y)
    if n == 0:
        return 0.0
    if m == 0:
        return float(cutoff)
    D = np.minimum(np.hypot(*(X[:, None, :] - Y[None, :, :]).transpose(2, 0, 1)), cutoff)
    return (_assignment_cost(D) + cutoff * (n - m)) / n


def located(truth_xy: np.ndarray, est_xy: np.ndarray) -> float:
    """Share of the true targets within Chebyshev distance 1 of an estimated cell
    (model §16); 1 where there is no target."""
    T, E = np.asarray(truth_xy).reshape(-1, 2), np.asarray(est_xy).reshape(-1, 2)
    if len(T) == 0:
        return 1.0
    if len(E) == 0:
        return 0.0
    cheb = np.abs(T[:, None, :] - E[None, :, :]).max(axis=-1)
    return float((cheb.min(axis=1) <= 1).mean())


def support_metrics(truth, est, n1: int, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """(ospa, located), each (trials, T), of packed supports truth, est (trials, T,
    ceil(M / 8)) uint8 (`simulate.Record`) on a grid of n1 columns: cell m at (l, h) =
    (m mod n1, m div n1), distances in cells. Repeated pairs are computed once."""
    truth, est = np.asarray(truth, np.uint8), np.asarray(est, np.uint8)
    out_o = np.zeros(truth.shape[:2])
    out_l = np.zeros(truth.shape[:2])
    memo: dict = {}
    for idx in np.ndindex(*truth.shape[:2]):
        key = (truth[idx].tobytes(), est[idx].tobytes())
        if key not in memo:
            t, e = (np.flatnonzero(np.unpackbits(x)) for x in (truth[idx], est[idx]))
            txy = np.stack([t % n1, t // n1], axis=-1)
            exy = np.stack([e % n1, e // n1], axis=-1)
            memo[key] = (ospa(txy, exy, cutoff), located(txy, exy))
        out_o[idx], out_l[idx] = memo[key]
    return out_o, out_l


def second_half(x: np.ndarray) -> dict:
    """Mean and standard error over trials of each trial's mean over the second half of
    its measurements (x (trials, T))."""
    x = np.asarray(x, float)
    per_trial = x[:, x.shape[1] // 2 :].mean(axis=1)
    n = per_trial.shape[0]
    se = float(per_trial.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    return {"mean": float(per_trial.mean()), "se": se}


def completed_by(time: np.ndarray, budgets) -> np.ndarray:
    """(trials, B): how many of a trial's records (time (trials, T), completion order,
    inf for empty events) completed by each simulated time in `budgets` (B,), counted as
    a prefix of the running maximum of the completion times (a sync round records its
    completions in agent order)."""
    t = np.asarray(time, float)
    t = np.maximum.accumulate(np.where(np.isnan(t), np.inf, t), axis=1)
    return (t[:, :, None] <= np.asarray(budgets, float)[None, None, :]).sum(axis=1)


def at_times(x: np.ndarray, time: np.ndarray, budgets, before=0.0) -> np.ndarray:
    """x (trials, T, ...) at the last record completed by each simulated time in
    `budgets` (`completed_by`): (trials, B, ...); `before` where none had completed."""
    x = np.asarray(x, float)
    n = completed_by(time, budgets)
    v = x[np.arange(x.shape[0])[:, None], np.maximum(n - 1, 0)]
    return np.where((n > 0).reshape(n.shape + (1,) * (v.ndim - 2)), v, before)


def recovery_by_time(full: np.ndarray, time: np.ndarray, budgets):
    """Full recovery at each simulated-time budget (model §15's cost metrics): per trial
    the full recovery of its last record completed by the budget (0 before any), mean
    and SE over trials (B,)."""
    return mean_se(at_times(full, time, budgets))


def time_grid(time: np.ndarray, points: int = 400) -> np.ndarray:
    """`points` simulated times from 0 to the latest finite completion time."""
    t = np.asarray(time, float)
    top = float(t[np.isfinite(t)].max()) if np.isfinite(t).any() else 1.0
    return np.linspace(0.0, top, points)


def cost_until_recovery(
    full: np.ndarray, time: np.ndarray, travel: np.ndarray, thresholds=(0.5, 0.7), points=400
) -> dict:
    """What full recovery costs, for any policy (model §8, §15): full (trials, T) bool,
    time (trials, T) completion times, travel (trials, T, J) cumulative metres per agent.

    Per trial until its first full recovery: the simulated time (completion time of that
    record) and the metres per agent (`travel_until_recovery`); trials never recovered
    are left out and counted (`found`). Per threshold thr: the first simulated time of
    the grid (`time_grid`) at which mean full recovery over trials exceeds thr, with the
    band of mean +- se (`crossing`, in time units), and the mean metres per agent
    travelled by then."""
    full = np.asarray(full, bool)
    hit = full.any(axis=1)
    first = np.argmax(full, axis=1)
    t_first = np.asarray(time, float)[np.arange(full.shape[0]), first][hit]
    n = int(hit.sum())
    tr = travel_until_recovery(full, travel)
    out = {
        "time_mean": float(t_first.mean()) if n else None,
        "time_se": float(t_first.std(ddof=1) / np.sqrt(n)) if n > 1 else None,
        "metres_mean": tr["mean"],
        "metres_se": tr["se"],
        "found": n,
        "trials": int(full.shape[0]),
    }
    grid = time_grid(time, points)
    mean, se = recovery_by_time(full, time, grid)
    metres = at_times(np.asarray(travel, float).mean(axis=-1), time, grid).mean(axis=0)
    for thr in thresholds:
        i, lo, hi = (first_above(c, thr) for c in (mean, mean + se, mean - se))
        out[f"time_{thr:g}"] = None if i is None else float(grid[i - 1])
        out[f"time_{thr:g}_early"] = None if lo is None else float(grid[lo - 1])
        out[f"time_{thr:g}_late"] = None if hi is None else float(grid[hi - 1])
        out[f"metres_{thr:g}"] = None if i is None else float(metres[i - 1])
    return out


def paired_crossing(full_a, time_a, full_b, time_b, thr: float, n_boot=400, seed=0) -> dict:
    """The first simulated time at which mean full recovery exceeds thr, of a and of b
    (trials paired: trial i of both sees the same world), on one grid (`time_grid`),
    with a paired bootstrap over trials (the same resampled trials for both) of the
    difference a - b and the ratio a / b: their standard errors over the resamples in
    which both cross (`boot_n` of `n_boot`). None where a curve never crosses."""
    both = np.concatenate([np.asarray(time_a, float).ravel(), np.asarray(time_b, float).ravel()])
    grid = time_grid(both[None])
    at_a, at_b = at_times(full_a, time_a, grid), at_times(full_b, time_b, grid)

    def cross(x):
        i = first_above(x.mean(axis=0), thr)
        return None if i is None else float(grid[i - 1])

    ta, tb = cross(at_a), cross(at_b)
    rng = np.random.default_rng(seed)
    n = at_a.shape[0]
    diffs, ratios = [], []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        a, b = cross(at_a[idx]), cross(at_b[idx])
        if a is not None and b is not None and b > 0:
            diffs.append(a - b)
            ratios.append(a / b)
    sd = lambda x: float(np.std(x, ddof=1)) if len(x) > 1 else None  # noqa: E731
    ok = ta is not None and tb is not None and tb > 0
    return {
        "threshold": thr,
        "time_a": ta,
        "time_b": tb,
        "diff": ta - tb if ok else None,
        "diff_se": sd(diffs),
        "ratio": ta / tb if ok else None,
        "ratio_se": sd(ratios),
        "boot_n": len(diffs),
    }
