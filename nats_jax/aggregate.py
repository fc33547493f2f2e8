"""Aggregation: collect the jobs of a sweep into one tidy table and draw its figure.

    python -m nats_jax.aggregate DIR [DIR ...] [--out OUT] [--kind KIND]
                                 [--threshold 0.7] [--allow-mixed] [--cell-figures]

Every job folder holds `results.npz` and `summary.json` (written atomically by the
app). The table `table.csv` has one row per policy x cell x T with mean, standard
error and trial count of full recovery (and partial recovery); `thresholds.csv` one
row per policy x cell x threshold; kind `travel` adds travel.csv (metres per agent
until located) and `budget` budget.csv (targets located by a travel budget); kind
`noise` draws time to the threshold and recovery at the last T against sigma2, one
column per noise model. Cells that score the llr estimate (`estimate: llr`) are
lines of their own (dashed) in every figure. Jobs must
come from the same code version and agree on every setting that is not a cell
coordinate, unless `--allow-mixed`.

Multiruns draw no per-cell recovery.png (config key `figure`); `--cell-figures` draws
it into every job folder that lacks one, from its results.npz.

A folder with a partial or unreadable result (a killed job, a truncated file, a cell
another process is still writing) is skipped with a one-line warning naming it and
what is wrong; re-running the sweep recomputes it (resume).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from collections.abc import Iterable

import numpy as np

from nats_jax import metrics, store
from nats_jax.store import REPORT_ONLY, atomic_text

# Cell coordinates: config keys a sweep may vary; each becomes a table column.
CELL_KEYS = {
    "policy": "policy.name",
    "n1": "grid.n1",
    "n2": "grid.n2",
    "k": "k",
    "J": "J",
    "sigma2": "noise.sigma2",
    "band_scale": "noise.band_scale",
    "noise_model": "noise.model",
    "mode": "sim.mode",
    "jitter": "sim.jitter",
    "latency": "sim.latency",
    "p_drop": "sim.p_drop",
    "alpha": "reward.alpha",
    "radius": "reward.radius",
    "mu_s": "mu_s",
    "estimate": "estimate",
    "sensing": "sensing.kind",
}
THRESHOLDS = (0.5, 0.7)
KINDS = ("curves", "agents", "sparsity", "travel", "budget", "noise")


class AggregateError(ValueError):
    """Jobs that cannot be put in one table (mixed versions or settings, duplicates)."""


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for key, v in d.items():
        name = f"{prefix}{key}"
        if isinstance(v, dict):
            out.update(_flat(v, name + "."))
        else:
            out[name] = v
    return out


def _cell_value(v):
    return "-".join(f"{x:g}" for x in v) if isinstance(v, list) else v


def find_jobs(dirs: Iterable[str]) -> list[str]:
    """Job folders (holding summary.json or results.npz) under the given folders."""
    found = []
    for top in dirs:
        if not os.path.isdir(top):
            raise AggregateError(f"no such folder: {top}")
        for root, _, files in os.walk(top):
            if store.SUMMARY in files or store.RESULTS in files:
                found.append(root)
    return sorted(found)


# The arrays each figure kind reads from results.npz.
NEEDS = {"travel": ("travel",), "budget": ("travel", "found")}


def _read_job(path: str, needs: tuple[str, ...]) -> dict:
    """The summary of the job in `path` once its files hold what the table needs;
    ValueError (one line) if not."""
    try:
        with open(os.path.join(path, store.SUMMARY)) as f:
            summary = json.load(f)
        if not isinstance(summary.get("config"), dict):
            raise ValueError("no config in it")
    except FileNotFoundError:
        raise ValueError(f"partial result: no {store.SUMMARY}") from None
    except (OSError, ValueError, AttributeError) as e:
        raise ValueError(f"{store.SUMMARY} is unreadable ({e})") from None
    try:
        with np.load(os.path.join(path, store.RESULTS), allow_pickle=False) as r:
            arrays = {name: r[name] for name in ("full_recovery", "partial_recovery", *needs)}
    except FileNotFoundError:
        raise ValueError(f"partial result: no {store.RESULTS}") from None
    except Exception as e:  # zip, zlib, missing keys and OS errors alike: the file is bad
        raise ValueError(f"{store.RESULTS} is unreadable ({type(e).__name__}: {e})") from None
    shape = arrays["full_recovery"].shape
    if len(shape) != 2 or any(a.shape[:2] != shape for a in arrays.values()):
        raise ValueError(
            f"{store.RESULTS}: arrays of inconsistent shapes "
            f"{ {k: a.shape for k, a in arrays.items()} }"
        )
    return summary


def load_jobs(
    dirs: Iterable[str], allow_mixed: bool = False, needs: tuple[str, ...] = ()
) -> list[dict]:
    """[{path, cell: {column: value}, summary, results}], checked for consistency. A job
    whose files are partial or unreadable is skipped with a one-line warning on stderr."""
    jobs = []
    for path in find_jobs(dirs):
        try:
            summary = _read_job(path, needs)
        except ValueError as e:
            print(
                f"aggregate: warning: skipped {path}: {e}; rerun the sweep to recompute it",
                file=sys.stderr,
            )
            continue
        flat = _flat(summary["config"])
        cell = {col: _cell_value(flat.get(key)) for col, key in CELL_KEYS.items()}
        rest = {
            k: v
            for k, v in flat.items()
            if k not in CELL_KEYS.values() and k.split(".")[0] not in REPORT_ONLY
        }
        rest["code version"] = summary.get("provenance", {}).get("code")
        jobs.append({"path": path, "cell": cell, "rest": rest, "summary": summary})
    if not jobs:
        raise AggregateError(f"no job results (summary.json + results.npz) under {list(dirs)}")

    seen = {}
    for job in jobs:
        key = tuple(job["cell"].values())
        if key in seen:
            raise AggregateError(f"cell {job['cell']} appears twice: {seen[key]} and {job['path']}")
        seen[key] = job["path"]
    if not allow_mixed:
        ref = jobs[0]
        for job in jobs[1:]:
            diff = sorted(
                k
                for k in set(ref["rest"]) | set(job["rest"])
                if ref["rest"].get(k) != job["rest"].get(k)
            )
            if diff:
                shown = "; ".join(
                    f"{k}: {ref['rest'].get(k)!r} in {ref['path']} vs "
                    f"{job['rest'].get(k)!r} in {job['path']}"
                    for k in diff[:3]
                )
                raise AggregateError(
                    f"jobs differ in settings that are not cell coordinates "
                    f"({shown}); pass --allow-mixed to aggregate anyway"
                )
    return jobs


def rows(jobs: list[dict]) -> tuple[list[dict], list[dict]]:
    """(per-T rows, per-threshold rows) for the tidy tables."""
    per_t, per_thr = [], []
    for job in jobs:
        with np.load(os.path.join(job["path"], "results.npz")) as r:
            full, partial = r["full_recovery"], r["partial_recovery"]
        mean, se = metrics.mean_se(full)
        p_mean, p_se = metrics.mean_se(partial)
        n, J = full.shape[0], int(job["cell"]["J"])
        for t in range(full.shape[1]):
            per_t.append(
                {
                    **job["cell"],
                    "T": t + 1,
                    "time": (t + 1) / J,
                    "mean": mean[t],
                    "se": se[t],
                    "n": n,
                    "partial_mean": p_mean[t],
                    "partial_se": p_se[t],
                }
            )
        for thr in THRESHOLDS:
            per_thr.append(
                {
                    **job["cell"],
                    **metrics.crossing(mean, se, thr, J),
                    "n": n,
                    "T_max": full.shape[1],
                }
            )
    return per_t, per_thr


def travel_rows(jobs: list[dict]) -> list[dict]:
    """One row per job: metres per agent until the first full recovery (mean, SE)."""
    out = []
    for job in jobs:
        with np.load(os.path.join(job["path"], "results.npz")) as r:
            tr = metrics.travel_until_recovery(r["full_recovery"], r["travel"])
        out.append(
            {
                **job["cell"],
                "travel_mean": tr["mean"],
                "travel_se": tr["se"],
                "found": tr["found"],
                "trials": tr["trials"],
            }
        )
    return out


def budget_rows(jobs: list[dict], step: float) -> list[dict]:
    """Rows per job x travel budget (0, step, 2 step, ... up to the longest travel):
    targets located within the budget, mean and SE over trials."""
    loaded = []
    for job in jobs:
        with np.load(os.path.join(job["path"], "results.npz")) as r:
            loaded.append((job, r["found"], r["travel"]))
    top = max(float(t.mean(axis=-1).max()) for _, _, t in loaded)
    budgets = np.arange(0.0, top + step, step)
    out = []
    for job, found, travel in loaded:
        mean, se = metrics.found_by_budget(found, travel, budgets)
        out += [
            {**job["cell"], "budget_m": b, "found_mean": m, "found_se": e, "n": found.shape[0]}
            for b, m, e in zip(budgets, mean, se)
        ]
    return out


def write_csv(path: str, table: list[dict]):
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(table[0]))
    w.writeheader()
    for row in table:
        w.writerow({k: ("" if v is None else v) for k, v in row.items()})
    atomic_text(path, buf.getvalue())


def read_csv(path: str) -> list[dict]:
    """Rows of a table written by `write_csv`, numbers parsed, blanks as None."""

    def parse(v: str):
        if v == "":
            return None
        for kind in (int, float):
            try:
                return kind(v)
            except ValueError:
                pass
        return v

    with open(path, newline="") as f:
        return [{k: parse(v) for k, v in row.items()} for row in csv.DictReader(f)]


def aggregate(
    dirs: list[str],
    out: str,
    kind: str = "curves",
    threshold: float = 0.7,
    allow_mixed: bool = False,
    title: str = "",
    cell_figures: bool = False,
) -> dict:
    """Writes table.csv, thresholds.csv and the figure (PNG and PDF) into out; with
    cell_figures, also each job's recovery.png where it has none."""
    from nats_jax import plots

    jobs = load_jobs(dirs, allow_mixed, needs=NEEDS.get(kind, ()))
    if cell_figures:
        draw_cell_figures(jobs)
    per_t, per_thr = rows(jobs)
    os.makedirs(out, exist_ok=True)
    write_csv(os.path.join(out, "table.csv"), per_t)
    write_csv(os.path.join(out, "thresholds.csv"), per_thr)
    base = os.path.join(out, "figure")
    if kind == "curves":
        plots.curves_figure(per_t, base, title=title)
    elif kind == "travel":
        travel = travel_rows(jobs)
        write_csv(os.path.join(out, "travel.csv"), travel)
        plots.travel_figure(travel, base, title=title)
    elif kind == "budget":
        budget = budget_rows(jobs, step=50.0)
        write_csv(os.path.join(out, "budget.csv"), budget)
        plots.budget_figure(budget, base, title=title)
    elif kind in ("agents", "sparsity"):
        x = "J" if kind == "agents" else "k"
        plots.threshold_figure(
            [r for r in per_thr if r["threshold"] == threshold], x, base, title=title
        )
    elif kind == "noise":
        plots.noise_figure(
            per_t, [r for r in per_thr if r["threshold"] == threshold], base, title=title
        )
    else:
        raise AggregateError(f"unknown figure kind {kind!r}; allowed: {', '.join(KINDS)}")
    return {
        "jobs": len(jobs),
        "rows": len(per_t),
        "table": os.path.join(out, "table.csv"),
        "figure": base + ".png",
    }


def draw_cell_figures(jobs: list[dict]) -> int:
    """Draws recovery.png (as a single run draws it) into every job folder without one;
    returns how many it drew."""
    from nats_jax import plots

    drawn = 0
    for job in jobs:
        path = os.path.join(job["path"], store.PICTURE)
        if os.path.exists(path):
            continue
        cell = job["summary"]["cell"]
        with np.load(os.path.join(job["path"], store.RESULTS)) as r:
            curve = {cell["policy"]: (r["full_mean"], r["full_se"])}
        store.atomic(
            path,
            lambda tmp, curve=curve, cell=cell: plots.recovery_figure(
                curve, plots.cell_title(cell), tmp, J=cell["J"]
            ),
        )
        drawn += 1
    return drawn


def main(argv: list[str] | None = None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--out", default=None, help="default: the first folder")
    ap.add_argument("--kind", default="curves", choices=KINDS)
    ap.add_argument("--threshold", type=float, default=0.7, choices=THRESHOLDS)
    ap.add_argument("--title", default="")
    ap.add_argument("--allow-mixed", action="store_true")
    ap.add_argument(
        "--cell-figures", action="store_true", help="draw each job's recovery.png where missing"
    )
    args = ap.parse_args(argv)
    try:
        info = aggregate(
            args.dirs,
            args.out or args.dirs[0],
            args.kind,
            args.threshold,
            args.allow_mixed,
            args.title,
            args.cell_figures,
        )
    except AggregateError as e:
        print(f"aggregate: error: {e}", file=sys.stderr)
        sys.exit(2)
    print(
        f"aggregated {info['jobs']} jobs into {info['table']} ({info['rows']} rows); "
        f"figure {info['figure']}"
    )


if __name__ == "__main__":
    main()
