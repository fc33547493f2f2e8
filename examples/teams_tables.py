"""Tables and figures of experiment=guts_field and experiment=star_field (model §13),
from their multirun folders: docs/results/teams.md.

    python examples/teams_tables.py multirun/guts_field multirun/star_field docs/results

Full recovery within the mission budget is a trial's full recovery at its last record
(the metrics repeat after the budget ends); exposure is summary.json's.
"""

from __future__ import annotations

import glob
import json
import os
import sys

import numpy as np


def rows(root: str) -> list[dict]:
    out = []
    for f in sorted(glob.glob(os.path.join(root, "*", "summary.json"))):
        with open(f) as fh:
            s = json.load(fh)
        c, cfg = s["cell"], s["config"]
        with np.load(os.path.join(os.path.dirname(f), "results.npz")) as r:
            full, done = r["full_recovery"][:, -1], (r["agent"] >= 0).sum(axis=1)
        n = len(full)
        out.append(
            dict(
                policy=c["policy"], k=c["k"], J=c["J"],
                comm="off" if cfg["sim"]["p_drop"] == 1.0 else "on",
                full=full.mean(), se=full.std(ddof=1) / np.sqrt(n), trials=n,
                measurements=done.mean(), exposure=s["exposure"]["mean"],
                exposure_se=s["exposure"]["se"], run_s=s["run_s"],
            )
        )  # fmt: skip
    return sorted(out, key=lambda x: (x["k"], x["J"], x["comm"], x["policy"]))


def table(rs: list[dict]) -> str:
    head = (
        "| k | J | comm | policy | full recovery in budget (SE) | measurements | exposure (SE) |"
        " trials |\n|---|---|---|---|---|---|---|---|"
    )
    lines = [
        f"| {x['k']} | {x['J']} | {x['comm']} | {x['policy']} | {x['full']:.2f} ({x['se']:.2f}) "
        f"| {x['measurements']:.0f} | {x['exposure']:.1f} ({x['exposure_se']:.1f}) "
        f"| {x['trials']} |"
        for x in rs
    ]
    return "\n".join([head, *lines])


def figure(rs: list[dict], path: str, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted({(x["k"], x["J"], x["comm"]) for x in rs})
    policies = sorted({x["policy"] for x in rs})
    fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(groups)), 3.2))
    width = 0.8 / len(policies)
    for i, p in enumerate(policies):
        vals = [
            next((x for x in rs if (x["k"], x["J"], x["comm"]) == g and x["policy"] == p), None)
            for g in groups
        ]
        xs = np.arange(len(groups)) + i * width
        ax.bar(xs, [v["full"] if v else 0 for v in vals], width,
               yerr=[v["se"] if v else 0 for v in vals], label=p)  # fmt: skip
    ax.set_xticks(np.arange(len(groups)) + 0.4 - width / 2)
    ax.set_xticklabels([f"k={k} J={J}\ncomm {c}" for k, J, c in groups], fontsize=7)
    ax.set_ylabel("full recovery in budget")
    ax.set_ylim(0, 1)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncol=len(policies))
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    guts, star, out = sys.argv[1:4]
    for name, root in (("guts_field", guts), ("star_field", star)):
        rs = rows(root)
        if not rs:
            continue
        print(f"## {name}\n\n{table(rs)}\n\nrun_s summed: {sum(x['run_s'] for x in rs):.0f}\n")
        figure(rs, os.path.join(out, f"teams_{name}.png"), name)


if __name__ == "__main__":
    main()
