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
coordinate, unless `--allow-mixed`; with it, a setting that differs (a sweep over
`cast.simulations`, say) is a column of its own, named by its key. Two jobs are one
cell (refused: "appears twice") only where their whole configs agree.

Multiruns draw no per-cell recovery.png (config key `figure`); `--cell-figures` draws
it into every job folder that lacks one, from its results.npz.

A folder with a partial or unreadable result (a killed job, a truncated file, a cell
another process is still writing) is skipped with a one-line warning naming it and
what is wrong; re-running the sweep recomputes it (resume).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import os
import sys
from collections.abc import Iterable

import numpy as np

from nats_jax import metrics, schema, store
from nats_jax.store import REPORT_ONLY, atomic_text

# Cell coordinates: config keys a sweep may vary; each becomes a table column (the
# `column=` of its schema entry). team.kind: the team's name stands for its agents,
# scales and speeds.
CELL_KEYS = schema.cell_columns()
THRESHOLDS = schema.THRESHOLDS
KINDS = schema.AGGREGATE_KINDS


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
    if not isinstance(v, list):
        return v
    return "-".join(f"{x:g}" if isinstance(x, (int, float)) else str(x) for x in v)


def find_jobs(dirs: Iterable[str]) -> list[str]:
    """Job folders under the given folders: those holding summary.json or results.npz,
    and those a job made (Hydra's `.hydra` record, the result lock) without writing a
    result yet, so that `load_jobs` warns of them instead of passing them over."""
    found = []
    for top in dirs:
        if not os.path.isdir(top):
            raise AggregateError(f"no such folder: {top}")
        for root, subdirs, files in os.walk(top):
            subdirs[:] = sorted(d for d in subdirs if d != ".hydra")
            if store.SUMMARY in files or store.RESULTS in files or store.LOCK in files:
                found.append(root)
            elif ".hydra" in os.listdir(root):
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
    why = store.check_digest(path, summary)
    if why is not None:
        raise ValueError(why)
    shape = arrays["full_recovery"].shape
    if len(shape) != 2 or any(a.shape[:2] != shape for a in arrays.values()):
        raise ValueError(
            f"{store.RESULTS}: arrays of inconsistent shapes "
            f"{ {k: a.shape for k, a in arrays.items()} }"
        )
    return summary


@functools.cache
def _band_scale_applies(sensing: str) -> bool:
    """The sensor's own hint (`sensing.Hints.band_scale`, of the sensor built on the
    default cell): whether its readings follow the band scales, so that the column means
    something; True where the sensor cannot be built here (a module not on the path)."""
    from nats_jax import sensing as sensing_mod
    from nats_jax.types import Spec
    from nats_jax.world import make_grid

    spec = Spec(sensing=sensing)
    try:
        sensor = sensing_mod.load(spec, make_grid(spec.n1, spec.n2, spec.cell_size))
    except Exception:  # any failure of a user's module: keep the column
        return True
    return bool(sensor.hints.band_scale)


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
        if not _band_scale_applies(cell["sensing"]):  # e.g. region sensing (model §11)
            cell["band_scale"] = None
        rest = {
            k: v
            for k, v in flat.items()
            if k not in CELL_KEYS.values()
            and k.split(".")[0] not in REPORT_ONLY
            and not k.startswith("team.")  # named by team.kind (conf/team/)
        }
        rest["code version"] = summary.get("provenance", {}).get("code")
        jobs.append({"path": path, "cell": cell, "rest": rest, "summary": summary})
    if not jobs:
        raise AggregateError(f"no job results (summary.json + results.npz) under {list(dirs)}")

    # A cell's identity is its whole result config (every key but the report-only ones:
    # its coordinates and `rest`), so two jobs are one cell only where a rerun would take
    # one for the other (store.result_identity), whatever key a sweep varies.
    seen = {}
    for job in jobs:
        rest = {k: v for k, v in job["rest"].items() if k != "code version"}
        key = json.dumps([job["cell"], rest], sort_keys=True, default=str)
        if key in seen:
            raise AggregateError(f"cell {job['cell']} appears twice: {seen[key]} and {job['path']}")
        seen[key] = job["path"]
    if not allow_mixed:
        ref = jobs[0]
        for job in jobs[1:]:
            # A sensor's own options (sensing.sides, ...) differ only between two jobs of
            # one sensor: a pyramid job has no sides, a region job no pyramid options.
            other = ref["cell"]["sensing"] != job["cell"]["sensing"]
            diff = sorted(
                k
                for k in set(ref["rest"]) | set(job["rest"])
                if ref["rest"].get(k) != job["rest"].get(k)
                and not (other and k.startswith("sensing."))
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
    # A key outside the columns that differs between the jobs (a sweep over
    # cast.simulations, say) is a column of its own, named by the key, so that the
    # tables tell the cells apart; a sensor's own options only where they differ
    # between jobs of one sensor (the sensing column tells the others apart).
    keys = sorted({k for job in jobs for k in job["rest"]} - {"code version"})
    for k in keys:
        seen: dict = {}
        for job in jobs:
            group = job["cell"]["sensing"] if k.startswith("sensing.") else None
            value = json.dumps(job["rest"].get(k), sort_keys=True, default=str)
            seen.setdefault(group, set()).add(value)
        if any(len(values) > 1 for values in seen.values()):
            for job in jobs:
                job["cell"][k] = _cell_value(job["rest"].get(k))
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


def moving_rows(jobs: list[dict]) -> tuple[list[dict], list[dict]]:
    """(one row per job, one per job x T) of model §16's metrics, for the jobs whose
    results hold them (world.motion=walk): the second-half means of OSPA and of the
    located share (mean and SE over trials), and their mean curves."""
    per_job, per_t = [], []
    for job in jobs:
        with np.load(os.path.join(job["path"], "results.npz")) as r:
            if "ospa" not in r.files:
                continue
            o, loc = r["ospa"], r["located"]
        ho, hl = metrics.second_half(o), metrics.second_half(loc)
        per_job.append(
            {
                **job["cell"],
                "ospa_half_mean": ho["mean"],
                "ospa_half_se": ho["se"],
                "located_half_mean": hl["mean"],
                "located_half_se": hl["se"],
                "n": o.shape[0],
            }
        )
        om, lm = o.mean(axis=0), loc.mean(axis=0)
        per_t += [
            {**job["cell"], "T": t + 1, "ospa_mean": om[t], "located_mean": lm[t]}
            for t in range(o.shape[1])
        ]
    return per_job, per_t


def cost_rows(jobs: list[dict]) -> list[dict]:
    """One row per job, for every policy: the simulated time and the metres per agent
    until the first full recovery, and to mean full recovery at each of THRESHOLDS
    (`metrics.cost_until_recovery`)."""
    out = []
    for job in jobs:
        with np.load(os.path.join(job["path"], store.RESULTS)) as r:
            if not {"time", "travel"} <= set(r.files):
                continue  # a result written without them (none the app writes)
            c = metrics.cost_until_recovery(r["full_recovery"], r["time"], r["travel"], THRESHOLDS)
        out.append({**job["cell"], **c})
    return out


def time_rows(jobs: list[dict], points: int = 200) -> list[dict]:
    """Rows per job x simulated time (a common grid up to the latest completion): mean
    full recovery over trials and its SE at that time (`metrics.recovery_by_time`)."""
    loaded = []
    for job in jobs:
        with np.load(os.path.join(job["path"], store.RESULTS)) as r:
            loaded.append((job, r["full_recovery"], r["time"]))
    grid = metrics.time_grid(np.concatenate([t.ravel() for _, _, t in loaded])[None], points)
    out = []
    for job, full, time in loaded:
        mean, se = metrics.recovery_by_time(full, time, grid)
        out += [
            {**job["cell"], "sim_time": g, "mean": m, "se": e, "n": full.shape[0]}
            for g, m, e in zip(grid, mean, se)
        ]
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


def paired_rows(jobs: list[dict], a: str, b: str) -> tuple[list[dict], list[dict]]:
    """The paired comparison of policies a and b: (per-T rows, one time row per cell).

    Trial i of every policy sees the same world (same seed, same targets), so cells that
    differ only in the policy are compared trial by trial: at each T the mean of the
    per-trial differences of full recovery (a - b) with its standard error and 95%
    interval, beside the unpaired standard error of two independent bands; and the
    difference of the time to full recovery (restricted to T_max, metrics.restricted_time,
    in time units T/J) and of the area under the mean full-recovery curve
    (metrics.paired_area). Refuses (AggregateError) a pair whose seeds, trial counts or T
    differ: then trial i of the two is not the same world."""
    sides = [_side(x) for x in (a, b)]
    # seed and trials (columns where they differ) are checked below, not paired on.
    chosen = {"policy", "seed", "trials"} | {c for _, sel in sides for c in sel}
    by: dict = {}
    for job in jobs:
        coords = tuple((k, v) for k, v in job["cell"].items() if k not in chosen)
        for side, (name, sel) in zip((a, b), sides):
            if job["cell"]["policy"] == name and all(
                _same(job["cell"].get(c), v) for c, v in sel.items()
            ):
                by.setdefault(coords, {})[side] = job
    per_t, per_time = [], []
    for coords, policies in by.items():
        if a not in policies or b not in policies:
            continue
        ja, jb = policies[a], policies[b]
        full, when = [], []
        for job in (ja, jb):
            with np.load(os.path.join(job["path"], store.RESULTS)) as r:
                full.append(r["full_recovery"])
                when.append(r["time"] if "time" in r.files else None)
        for what, va, vb in (
            ("seed", ja["summary"]["cell"].get("seed"), jb["summary"]["cell"].get("seed")),
            ("trials", full[0].shape[0], full[1].shape[0]),
            ("T", full[0].shape[1], full[1].shape[1]),
        ):
            if va != vb:
                raise AggregateError(
                    f"paired {a} - {b}: {ja['path']} has {what} {va}, {jb['path']} has {vb}; "
                    "a paired comparison needs the same seed, trials and T (trial i of both "
                    "the same world)"
                )
        cell = dict(coords)
        J = int(cell["J"])
        d = metrics.paired_difference(*full)
        for t in range(full[0].shape[1]):
            per_t.append(
                {
                    **cell,
                    "a": a,
                    "b": b,
                    "T": t + 1,
                    "time": (t + 1) / J,
                    **{k: d[k][t] for k in ("diff", "se", "lo", "hi", "unpaired_se")},
                    "n": d["n"],
                }
            )
        times = [metrics.restricted_time(f) / J for f in full]
        dt = metrics.paired_difference(times[0][:, None], times[1][:, None])
        per_time.append(
            {
                **cell,
                "a": a,
                "b": b,
                "time_a": float(times[0].mean()),
                "time_b": float(times[1].mean()),
                **{k: float(dt[k][0]) for k in ("diff", "se", "lo", "hi", "unpaired_se")},
                "n": dt["n"],
                # area under the mean full-recovery curve, paired (bootstrap SE too)
                **metrics.paired_area(*full),
                "recovered_a": int(full[0].any(axis=1).sum()),
                "recovered_b": int(full[1].any(axis=1).sum()),
                "T_max": full[0].shape[1],
                # simulated time to mean full recovery thr (model §15), paired bootstrap
                **{
                    f"sim_{k}_{thr:g}": v
                    for thr in (THRESHOLDS if all(w is not None for w in when) else ())
                    for k, v in metrics.paired_crossing(
                        full[0], when[0], full[1], when[1], thr
                    ).items()
                    if k != "threshold"
                },
            }
        )
    if not per_t:
        raise AggregateError(
            f"paired {a} - {b}: no cell has results of both policies "
            f"(policies found: {sorted({j['cell']['policy'] for j in jobs})})"
        )
    return per_t, per_time


def _side(text: str) -> tuple[str, dict]:
    """A side of --paired: a policy, optionally with cell coordinates that pick its
    cell, `cast@cost=0.3` (policy cast, column cost 0.3); the chosen columns are left
    out of the pairing (`cast@cost=0.3,nats@alpha=0.1` pairs those two cells)."""
    name, *sel = text.split("@")
    pairs = [x.partition("=") for x in sel]
    if any(not c or not eq for c, eq, _ in pairs):
        raise AggregateError(f"paired side {text!r}: give POLICY or POLICY@COLUMN=VALUE[@...]")
    return name, {c: v for c, _, v in pairs}


def _same(value, text: str) -> bool:
    """A cell coordinate equals a selector's text (numbers compared as numbers)."""
    try:
        return value is not None and float(value) == float(text)
    except (TypeError, ValueError):
        return str(value) == text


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
    paired: tuple[str, str] | None = None,
) -> dict:
    """Writes table.csv, thresholds.csv and the figure (PNG and PDF) into out; with
    cell_figures, also each job's recovery.png where it has none; with paired (a, b),
    paired.csv, paired_time.csv and paired.png (see `paired_rows`)."""
    from nats_jax import plots

    if os.path.exists(out) and not os.path.isdir(out):
        raise AggregateError(f"--out {out} is a file, not a folder")
    if kind not in KINDS:
        raise AggregateError(f"unknown figure kind {kind!r}; allowed: {', '.join(KINDS)}")
    jobs = load_jobs(dirs, allow_mixed, needs=NEEDS.get(kind, ()))
    # The paired comparison is computed before anything is written: a policy it names
    # that the folders lack refuses the whole call, leaving --out as it was.
    pairs = paired_rows(jobs, *paired) if paired else None
    if cell_figures:
        draw_cell_figures(jobs)
    per_t, per_thr = rows(jobs)
    os.makedirs(out, exist_ok=True)
    write_csv(os.path.join(out, "table.csv"), per_t)
    write_csv(os.path.join(out, "thresholds.csv"), per_thr)
    moving, moving_t = moving_rows(jobs)
    if moving:  # model §16's metrics (world.motion=walk)
        write_csv(os.path.join(out, "moving.csv"), moving)
        write_csv(os.path.join(out, "moving_t.csv"), moving_t)
    cost = cost_rows(jobs)  # every policy (model §15)
    if cost:
        write_csv(os.path.join(out, "cost.csv"), cost)
    base = os.path.join(out, "figure")
    if kind == "curves":
        plots.curves_figure(per_t, base, title=title)
    elif kind == "travel":
        travel = travel_rows(jobs)
        write_csv(os.path.join(out, "travel.csv"), travel)
        plots.travel_figure(travel, base, title=title)
    elif kind == "cost":
        by_time = time_rows(jobs)
        write_csv(os.path.join(out, "recovery_time.csv"), by_time)
        plots.time_figure(by_time, base, title=title)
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
    info = {
        "jobs": len(jobs),
        "rows": len(per_t),
        "table": os.path.join(out, "table.csv"),
        "figure": base + ".png",
    }
    if paired:
        p_t, p_time = pairs
        write_csv(os.path.join(out, "paired.csv"), p_t)
        write_csv(os.path.join(out, "paired_time.csv"), p_time)
        plots.paired_figure(p_t, os.path.join(out, "paired"), title=title)
        info["paired"] = os.path.join(out, "paired.csv")
    return info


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


def _pair(text: str | None) -> tuple[str, str] | None:
    if text is None:
        return None
    names = [p.strip() for p in text.split(",")]
    if len(names) != 2 or not all(names):
        print(f"aggregate: error: --paired {text!r}: give two policies, A,B", file=sys.stderr)
        sys.exit(2)
    return names[0], names[1]


def main(argv: list[str] | None = None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--out", default=None, help="default: the first folder")
    ap.add_argument("--kind", default="curves", choices=KINDS)
    ap.add_argument("--threshold", type=float, default=0.7, choices=THRESHOLDS)
    ap.add_argument("--title", default="")
    ap.add_argument("--allow-mixed", action="store_true")
    ap.add_argument(
        "--paired",
        default=None,
        metavar="A,B",
        help="two policies compared trial by trial: paired.csv, paired_time.csv, paired.png",
    )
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
            _pair(args.paired),
        )
    except AggregateError as e:
        print(f"aggregate: error: {e}", file=sys.stderr)
        sys.exit(2)
    except OSError as e:  # an unwritable --out folder, a full disk
        print(
            f"aggregate: error: cannot write into {args.out or args.dirs[0]}: {e}", file=sys.stderr
        )
        sys.exit(2)
    print(
        f"aggregated {info['jobs']} jobs into {info['table']} ({info['rows']} rows); "
        f"figure {info['figure']}" + (f"; paired {info['paired']}" if "paired" in info else "")
    )


if __name__ == "__main__":
    main()
