"""Tables and figures of experiment=guts_field and experiment=star_field (model §13),
from their multirun folders: docs/results/teams.md.

    python examples/teams_tables.py --guts multirun/guts_field \\
        --star multirun/star_field multirun/star_field_wv --full multirun/guts_full \\
        --out docs/results

Full recovery within the mission budget is a trial's full recovery at its last record
(the metrics repeat after the budget ends); exposure is summary.json's. STAR's weight
w_v is `reward.risk`, or 1 where a star cell leaves it 0 (`policy=star`); NATS's is 0.
"""

from __future__ import annotations

import argparse
import glob
import json
import os

import numpy as np


def rows(roots: list[str]) -> list[dict]:
    out = []
    for root in roots:
        for f in sorted(glob.glob(os.path.join(root, "*", "summary.json"))):
            with open(f) as fh:
                s = json.load(fh)
            c, cfg = s["cell"], s["config"]
            with np.load(os.path.join(os.path.dirname(f), "results.npz")) as r:
                full, done = r["full_recovery"][:, -1], (r["agent"] >= 0).sum(axis=1)
                exp_trial = r["exposure"].sum(axis=1)
                by_time = _by_time(r["full_recovery"], r["time"], cfg["sim"]["budget"])
            n = len(full)
            risk = float(cfg["reward"]["risk"])
            w_v = (risk if risk > 0 else 1.0) if c["policy"] == "star" else risk
            tau = cfg["noise"]["detect_threshold"]
            out.append(
                dict(
                    policy=c["policy"], k=c["k"], J=c["J"],
                    comm="off" if cfg["sim"]["p_drop"] == 1.0 else "on",
                    w_v=w_v, tau="off" if tau is None else f"{tau:g}",
                    size=f"{cfg['grid']['n1']} x {cfg['grid']['n2']}",
                    budget=cfg["sim"]["budget"], T=cfg["T"],
                    full=full.mean(), se=full.std(ddof=1) / np.sqrt(n), trials=n,
                    measurements=done.mean(), at_T=int((done >= cfg["T"]).sum()),
                    exposure=s["exposure"]["mean"], exposure_se=s["exposure"]["se"],
                    run_s=s["run_s"], by_time=by_time,
                    full_trial=full.astype(float), exp_trial=exp_trial,
                )
            )  # fmt: skip
    keys = ("k", "J", "comm", "policy", "w_v")
    return sorted(out, key=lambda x: (x["tau"] != "off", x["tau"], *(x[c] for c in keys)))


def _by_time(full, time, budget, pieces: int = 4) -> dict:
    """{t: (mean, SE)} of the full recovery at mission time t (the last record that
    completed by t; no record: 0), t = budget / pieces, ..., budget. Decisions do not
    read the budget, so a longer mission's run at t is the shorter mission's run."""
    out = {}
    for i in range(1, pieces + 1):
        t = budget * i / pieces
        n = (time <= t).sum(axis=1)
        f = np.where(n > 0, full[np.arange(len(n)), np.maximum(n - 1, 0)], 0.0)
        out[t] = (f.mean(), f.std(ddof=1) / np.sqrt(len(f)))
    return out


def by_time_table(rs: list[dict]) -> str:
    ts = sorted(rs[0]["by_time"])
    head = (
        "| policy | " + " | ".join(f"t = {t:g}" for t in ts) + " |\n" + "|---" * (len(ts) + 1) + "|"
    )
    lines = [
        f"| {x['policy']} ({x['trials']} trials) | "
        + " | ".join(f"{x['by_time'][t][0]:.2f} ({x['by_time'][t][1]:.2f})" for t in ts)
        + " |"
        for x in rs
    ]
    return "\n".join([head, *lines])


def table(rs: list[dict], star: bool = False) -> str:
    cols = "| k | J | comm |" + (" detector | policy | w_v |" if star else " policy |")
    head = (
        f"{cols} full recovery in budget (SE) | measurements | exposure (SE) | trials |\n"
        + "|---" * (cols.count("|") - 1 + 4)
        + "|"
    )
    lines = []
    for x in rs:
        lead = f"| {x['k']} | {x['J']} | {x['comm']} |"
        if star:
            det = "off" if x["tau"] == "off" else f"y > {x['tau']}"
            lead += f" {det} | {x['policy']} | {x['w_v']:g} |"
        else:
            lead += f" {x['policy']} |"
        lines.append(
            f"{lead} {x['full']:.2f} ({x['se']:.2f}) | {x['measurements']:.0f} "
            f"| {x['exposure']:.1f} ({x['exposure_se']:.1f}) | {x['trials']} |"
        )
    return "\n".join([head, *lines])


def paired(rs: list[dict]) -> str:
    """STAR against NATS trial by trial (the same seeds: the same targets and noise
    streams): differences of full recovery and exposure, mean (SE of the mean)."""
    head = (
        "| k | detector | w_v | recovery STAR - NATS (SE) | exposure STAR - NATS (SE) "
        "| exposure change |\n|---|---|---|---|---|---|"
    )
    lines = []
    for x in rs:
        if x["policy"] != "star":
            continue
        base = next(
            b for b in rs if b["policy"] == "nats" and (b["k"], b["tau"]) == (x["k"], x["tau"])
        )
        dr = x["full_trial"] - base["full_trial"]
        de = x["exp_trial"] - base["exp_trial"]
        se = lambda d: d.std(ddof=1) / np.sqrt(len(d))  # noqa: E731
        det = "off" if x["tau"] == "off" else f"y > {x['tau']}"
        rel = 100 * de.mean() / base["exp_trial"].mean()
        lines.append(
            f"| {x['k']} | {det} | {x['w_v']:g} | {dr.mean():+.2f} ({se(dr):.2f}) "
            f"| {de.mean():+.1f} ({se(de):.1f}) | {rel:+.0f}% |"
        )
    return "\n".join([head, *lines])


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def bars(rs: list[dict], path: str, title: str):
    plt = _plt()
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
    plt.close(fig)


def tradeoff(rs: list[dict], path: str):
    """Exposure against full recovery in budget, one point per policy and weight (SE
    bars on both), a panel per k and detector setting."""
    plt = _plt()
    panels = sorted({(x["tau"], x["k"]) for x in rs}, key=lambda p: (p[0] != "off", p))
    rows_ = 2 if len(panels) % 2 == 0 and len(panels) > 2 else 1
    cols = len(panels) // rows_
    fig, axes = plt.subplots(rows_, cols, figsize=(3.6 * cols, 3.0 * rows_), squeeze=False)
    for ax, (tau, k) in zip(axes.ravel(), panels, strict=True):
        pts = sorted((x for x in rs if (x["tau"], x["k"]) == (tau, k)), key=lambda x: x["w_v"])
        for x in pts:
            color = "tab:blue" if x["policy"] == "nats" else "tab:red"
            ax.errorbar(x["full"], x["exposure"], xerr=x["se"], yerr=x["exposure_se"],
                        fmt="o", color=color, ms=4, capsize=2)  # fmt: skip
            label = "NATS/GUTS" if x["policy"] == "nats" else f"w_v={x['w_v']:g}"
            ax.annotate(label, (x["full"], x["exposure"]), fontsize=6,
                        xytext=(4, 3), textcoords="offset points")  # fmt: skip
        star = [x for x in pts if x["policy"] == "star"]
        ax.plot([x["full"] for x in star], [x["exposure"] for x in star], "-", color="tab:red",
                lw=0.6, alpha=0.6)  # fmt: skip
        ax.set_xlabel("full recovery in budget")
        ax.set_ylabel("exposure")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, None)
        det = "no detector threshold" if tau == "off" else f"detector y > {tau}"
        ax.set_title(f"k = {k}, {det}", fontsize=8)
    fig.suptitle("STAR field: exposure against recovery (blue NATS, red STAR by w_v)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--guts", nargs="*", default=[])
    ap.add_argument("--star", nargs="*", default=[])
    ap.add_argument("--full", nargs="*", default=[])
    ap.add_argument("--out", default="docs/results")
    a = ap.parse_args()
    for name, roots in (("guts_field", a.guts), ("star_field", a.star), ("guts_full", a.full)):
        rs = rows(roots)
        if not rs:
            continue
        print(f"## {name}\n\n{table(rs, star=name == 'star_field')}\n")
        run_s, at_t = sum(x["run_s"] for x in rs), sum(x["at_T"] for x in rs)
        print(f"run_s summed: {run_s:.0f}; trials ending at T: {at_t}; {rs[0]['size']}\n")
        if name == "guts_full":
            for roots_one in roots:
                one = rows([roots_one])
                print(f"full recovery by mission time, {roots_one}:\n\n{by_time_table(one)}\n")
        if name == "star_field":
            print(f"{paired(rs)}\n")
            tradeoff(rs, os.path.join(a.out, "teams_star_tradeoff.png"))
        else:
            bars(rs, os.path.join(a.out, f"teams_{name}.png"), name)


if __name__ == "__main__":
    main()
