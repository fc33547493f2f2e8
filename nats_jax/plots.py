"""Figures (matplotlib, headless)."""

from __future__ import annotations

import functools

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def se_band(ax, x, mean, se, label=None, color=None, alpha=0.2, clip=(0, 1), ls="-"):
    """The mean curve against x with a shaded band of +-1 standard error (cut to `clip`;
    None: not cut); returns the line."""
    mean, se = np.asarray(mean), np.asarray(se)
    lo, hi = mean - se, mean + se
    if clip is not None:
        lo, hi = np.clip(lo, *clip), np.clip(hi, *clip)
    (line,) = ax.plot(x, mean, label=label, color=color, ls=ls)
    ax.fill_between(x, lo, hi, color=line.get_color(), alpha=alpha, linewidth=0)
    return line


def cell_title(cell: dict) -> str:
    """The title of a cell's recovery.png, from its summary's `cell`."""
    return (
        f"{cell['policy']}: {cell['grid'][0]}x{cell['grid'][1]}, k={cell['k']}, J={cell['J']}, "
        f"sigma2={float(cell['sigma2']):g}, {cell['trials']} trials"
    )


def recovery_figure(
    curves: dict[str, tuple[np.ndarray, np.ndarray]], title: str, path: str, J: int | None = None
):
    """Mean full-recovery rate with a standard-error band, one line per label.

    With J given, a top axis shows time T/J."""
    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=120)
    for label, (mean, se) in curves.items():
        se_band(ax, np.arange(1, len(mean) + 1), mean, se, label=label, alpha=0.25)
    ax.set_xlabel("number of measurements T")
    ax.set_ylabel("full recovery rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    if J:
        top = ax.secondary_xaxis("top", functions=(lambda t: t / J, lambda u: u * J))
        top.set_xlabel("time T/J", fontsize=9)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right")
    # Fixed margins for this one layout (tight_layout measured every text box again:
    # about a third of the figure's time, drawn once per cell of a sweep).
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.13, top=0.80 if J else 0.9)
    fig.savefig(path)
    plt.close(fig)


@functools.cache
def _shown(policy: str) -> tuple[str, str | None]:
    """(label, colour) a policy declares of itself (`Policy.label`, `Policy.color`, read
    through `policies.declared` on the default cell), the same in every figure; its name
    and no colour where it declares none or cannot be built here (a module not on the
    path)."""
    from nats_jax.policies import declared
    from nats_jax.types import Spec

    try:
        pol = declared(Spec(policy=policy))
    except Exception:  # any failure of a user's module: the figure still draws
        return policy, None
    return pol.label or policy, pol.color


LLR = " +llr"  # suffix of a line whose cells score the llr estimate (`estimate: llr`)
SENSOR = " +"  # separates a line's policy from its sensor, where not the default sensor


def _default_sensor() -> str:
    from nats_jax import schema

    return schema.DEFAULTS.sensing.kind


def _line(row: dict) -> str:
    """The figure line of a table row: its policy, with " +<sensor>" appended for cells
    of a sensor other than the default (`sensing=region`: " +region") and LLR for the
    llr estimate."""
    sensor = row.get("sensing")
    other = sensor and sensor != _default_sensor()
    return (
        row["policy"]
        + (f"{SENSOR}{sensor}" if other else "")
        + (LLR if row.get("estimate") == "llr" else "")
    )


def _parts(line: str) -> tuple[str, str | None, bool]:
    """(policy, sensor or None for the default, llr) of a figure line."""
    llr = line.endswith(LLR)
    rest = line.removesuffix(LLR)
    policy, _, sensor = rest.partition(SENSOR)
    return policy, sensor or None, llr


def _style(line: str):
    """(label, colour, line style): a policy's own; the same colour dotted for a sensor
    other than the default, dashed for the llr estimate."""
    policy, sensor, llr = _parts(line)
    label, color = _shown(policy)
    ls = "-"
    if sensor:
        label, ls = f"{label}, {sensor} sensing", ":"
    if llr:
        label, ls = f"{label}, LLR estimate", "--" if ls == "-" else "-."
    return label, color, ls


def _order(lines):
    """Built-in policies in their order (`policies.available`, others after, by name),
    each before its other-sensor and llr lines."""
    from nats_jax.policies import available

    known = available()

    def key(line):
        b, sensor, llr = _parts(line)
        return (known.index(b) if b in known else len(known), b, sensor or "", llr)

    return sorted(set(lines), key=key)


def _save(fig, base: str):
    from nats_jax import store

    for ext in ("png", "pdf"):
        store.atomic(f"{base}.{ext}", fig.savefig)
    plt.close(fig)


def curves_figure(table: list[dict], base: str, title: str = ""):
    """Full recovery against measurements T (left) and time T/J (right), mean with a
    standard-error band, one line per policy. Writes base.png and base.pdf."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.9), dpi=120, sharey=True)
    for line in _order({_line(r) for r in table}):
        rs = sorted((r for r in table if _line(r) == line), key=lambda r: r["T"])
        label, color, ls = _style(line)
        mean = np.array([r["mean"] for r in rs])
        se = np.array([r["se"] for r in rs])
        for ax, x in zip(axes, (np.array([r["T"] for r in rs]), np.array([r["time"] for r in rs]))):
            se_band(ax, x, mean, se, label=label, color=color, ls=ls)
    axes[0].set_xlabel("number of measurements T")
    axes[1].set_xlabel("time T/J")
    axes[0].set_ylabel("full recovery rate")
    for ax in axes:
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[1].legend(loc="lower right", fontsize=8)
    n = table[0]["n"] if table else 0
    fig.suptitle(f"{title} ({n} trials, mean and standard error)".strip(), fontsize=10)
    fig.tight_layout()
    _save(fig, base)


def time_figure(table: list[dict], base: str, title: str = ""):
    """Full recovery against simulated time (model §15's cost metrics), mean with a
    standard-error band, one line per policy and travel or cost weight (alpha,
    lambda = reward.cost where set). Writes base.png and base.pdf."""
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)

    def weight(r):
        return (r.get("alpha") or 0.0, r.get("cost") or 0.0)

    lines = {(_line(r), weight(r)) for r in table}
    order = _order({line for line, _ in lines})
    styles = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))
    for line in order:
        ws = sorted(w for ln, w in lines if ln == line)
        for i, w in enumerate(ws):
            rs = sorted(
                (r for r in table if _line(r) == line and weight(r) == w),
                key=lambda r: r["sim_time"],
            )
            label, color, _ = _style(line)
            parts = [f"alpha = {w[0]:g}" if w[0] else "", f"lambda = {w[1]:g}" if w[1] else ""]
            label = ", ".join([label] + [p for p in parts if p])
            x = np.array([r["sim_time"] for r in rs])
            mean = np.array([r["mean"] for r in rs])
            se = np.array([r["se"] for r in rs])
            se_band(ax, x, mean, se, label=label, color=color, ls=styles[i % len(styles)])
    ax.set_xlabel("simulated time (task durations, travel included)")
    ax.set_ylabel("full recovery rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=7)
    n = table[0]["n"] if table else 0
    fig.suptitle(f"{title} ({n} trials, mean and standard error)".strip(), fontsize=10)
    fig.tight_layout()
    _save(fig, base)


def threshold_figure(thr_rows: list[dict], x: str, base: str, title: str = ""):
    """Time T/J to reach mean full recovery > threshold against x ("J" or "k"), one line
    per policy; the bars span the standard-error band of the crossing. Cells where a
    policy never reached the threshold are left out and listed under the plot."""
    fig, ax = plt.subplots(figsize=(6, 4.2), dpi=120)
    missing = []
    thr = thr_rows[0]["threshold"] if thr_rows else None
    for line in _order({_line(r) for r in thr_rows}):
        rs = sorted((r for r in thr_rows if _line(r) == line), key=lambda r: r[x])
        label, color, ls = _style(line)
        got = [r for r in rs if r["time"] is not None]
        never = [r[x] for r in rs if r["time"] is None]
        if never:
            missing.append(f"{label} ({x} = {', '.join(str(v) for v in never)})")
        if not got:
            continue
        xs = np.array([r[x] for r in got], float)
        ys = np.array([r["time"] for r in got])
        lo = np.array([r["time_early"] for r in got])
        hi = np.array(
            [r["time_late"] if r["time_late"] is not None else r["T_max"] / r["J"] for r in got]
        )
        ax.errorbar(
            xs,
            ys,
            yerr=[ys - lo, hi - ys],
            marker="o",
            ms=4,
            capsize=3,
            label=label,
            color=color,
            ls=ls,
        )
    if x == "J":
        ax.set_xscale("log", base=2)
        ax.set_xlabel("number of agents J")
    else:
        ax.set_xlabel("number of targets k")
    ax.set_ylabel(f"time T/J to full recovery > {thr}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if missing:
        fig.text(0.01, 0.01, "never reached within T: " + "; ".join(missing), fontsize=7, wrap=True)
    ax.set_title(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.06 if missing else 0, 1, 1))
    _save(fig, base)


def travel_figure(rows: list[dict], base: str, title: str = ""):
    """Metres travelled per agent until the target is located: mean and SE per policy."""
    rows = [r for r in rows if r["travel_mean"] is not None]
    rows = sorted(rows, key=lambda r: _order([x["policy"] for x in rows]).index(r["policy"]))
    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=120)
    labels = [_style(r["policy"])[0] for r in rows]
    colors = [_style(r["policy"])[1] for r in rows]
    means = [r["travel_mean"] for r in rows]
    ax.bar(labels, means, yerr=[r["travel_se"] or 0 for r in rows], color=colors, capsize=4)
    for i, r in enumerate(rows):
        ax.text(
            i,
            means[i] + (r["travel_se"] or 0),
            f"{means[i]:.0f} m\n{r['found']}/{r['trials']}",
            ha="center",
            va="bottom",
            fontsize=8,
        )
    ax.set_ylabel("metres per agent until located")
    ax.set_ylim(0, max(m + (r["travel_se"] or 0) for m, r in zip(means, rows)) * 1.2)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    _save(fig, base)


def _setting(row: dict) -> tuple[float, float]:
    """A cell's travel setting (alpha, radius; a blank radius is unlimited)."""
    alpha, radius = row.get("alpha"), row.get("radius")
    return (0.0 if alpha is None else alpha, np.inf if radius is None else radius)


def _setting_label(alpha: float, radius: float) -> str:
    return f"alpha = {alpha:g}" + ("" if np.isinf(radius) else f", radius = {radius:g} m")


def budget_figure(rows: list[dict], base: str, title: str = ""):
    """Targets located against the travel budget per agent, mean and SE per policy;
    one panel per travel setting (alpha, radius) when the cells vary it. A policy with
    no travel term (run only at the default setting, alpha 0 and no radius, while other
    policies vary it: point in terrain_targets) is drawn in every panel."""
    plain = (0.0, np.inf)
    varied = {r["policy"] for r in rows if _setting(r) != plain}
    reference = [r for r in rows if r["policy"] not in varied]
    settings = sorted({_setting(r) for r in rows if r["policy"] in varied}) or [plain]
    n = len(settings)
    fig, axes = plt.subplots(
        1, n, figsize=(5.5 if n == 1 else 4.2 * n, 3.8), dpi=120, sharey=True, squeeze=False
    )
    for ax, setting in zip(axes[0], settings):
        mine = [r for r in rows if _setting(r) == setting and r["policy"] in varied]
        mine += reference
        for pol in _order({r["policy"] for r in mine}):
            rs = sorted((r for r in mine if r["policy"] == pol), key=lambda r: r["budget_m"])
            label, color, _ = _style(pol)
            x = np.array([r["budget_m"] for r in rs])
            m = np.array([r["found_mean"] for r in rs])
            e = np.array([r["found_se"] for r in rs])
            se_band(ax, x, m, e, label=label, color=color, clip=None)
        ax.set_xlabel("travel budget per agent (m)")
        ax.grid(alpha=0.3)
        if n > 1:
            ax.set_title(_setting_label(*setting), fontsize=9)
    axes[0, 0].set_ylabel("targets located")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, base)


def noise_figure(per_t: list[dict], thr_rows: list[dict], base: str, title: str = ""):
    """Against the noise level sigma2 (log axis), one column of panels per noise model:
    time T/J to mean full recovery > threshold (top; hollow markers at the top of the
    axis where it was not reached within T) and mean full recovery at the last T with
    its standard error (bottom); one line per policy, dashed for the llr estimate."""
    found = {r["noise_model"] for r in thr_rows}
    models = [m for m in ("one_sided", "gaussian") if m in found] + sorted(
        found - {"one_sided", "gaussian"}
    )
    sigma2s = sorted({r["sigma2"] for r in thr_rows})
    T_max = max(r["T"] for r in per_t)
    last = [r for r in per_t if r["T"] == T_max]
    ceiling = max(r["T_max"] / r["J"] for r in thr_rows)
    thr = thr_rows[0]["threshold"]
    fig, axes = plt.subplots(
        2, len(models), figsize=(5.2 * len(models), 7.4), dpi=120, sharex=True, squeeze=False
    )
    for col, model in enumerate(models):
        top, bottom = axes[0, col], axes[1, col]
        for line in _order({_line(r) for r in thr_rows if r["noise_model"] == model}):
            label, color, ls = _style(line)
            rs = sorted(
                (r for r in thr_rows if r["noise_model"] == model and _line(r) == line),
                key=lambda r: r["sigma2"],
            )
            x = np.array([r["sigma2"] for r in rs], float)
            y = np.array([ceiling if r["time"] is None else r["time"] for r in rs])
            (h,) = top.plot(x, y, color=color, ls=ls, label=label)
            never = np.array([r["time"] is None for r in rs])
            top.plot(x[~never], y[~never], "o", ms=4, color=h.get_color())
            top.plot(x[never], y[never], "o", ms=5, mfc="none", color=h.get_color())
            rs = sorted(
                (r for r in last if r["noise_model"] == model and _line(r) == line),
                key=lambda r: r["sigma2"],
            )
            x = np.array([r["sigma2"] for r in rs], float)
            m, e = np.array([r["mean"] for r in rs]), np.array([r["se"] for r in rs])
            bottom.errorbar(x, m, yerr=e, marker="o", ms=4, capsize=3, color=color, ls=ls)
        top.set_title(f"{model.replace('_', '-')} noise", fontsize=10)
        top.set_ylim(0, ceiling * 1.05)
        bottom.set_ylim(-0.03, 1.03)
        bottom.set_xlabel("noise variance sigma2 (band 0)")
        for ax in (top, bottom):
            ax.set_xscale("log")
            ax.set_xticks(sigma2s, [f"{v:g}" for v in sigma2s], fontsize=8)
            ax.minorticks_off()
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel(f"time T/J to full recovery > {thr}\n(hollow: not within T)")
    axes[1, 0].set_ylabel(f"full recovery at T = {T_max}")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8)
    n = per_t[0]["n"] if per_t else 0
    fig.suptitle(f"{title} ({n} trials)".strip(), fontsize=10)
    fig.tight_layout(rect=(0, 0.03 + 0.025 * -(-len(labels) // 4), 1, 1))
    _save(fig, base)


def paired_figure(rows: list[dict], base: str, title: str = ""):
    """Paired difference of full recovery a - b against T, one line per cell, with its
    95% interval (filled) and the interval two independent bands would give (dotted).
    rows: `aggregate.paired_rows`' per-T rows. Writes base.png and base.pdf."""
    from nats_jax.metrics import Z95

    coords = [
        k
        for k in rows[0]
        if k not in ("a", "b", "T", "time", "diff", "se", "lo", "hi", "unpaired_se", "n")
    ]
    varying = [k for k in coords if len({r[k] for r in rows}) > 1]
    cells: dict = {}
    for r in rows:
        cells.setdefault(tuple(r[k] for k in varying), []).append(r)
    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=120)
    for key, rs in cells.items():
        rs = sorted(rs, key=lambda r: r["T"])
        t = np.array([r["T"] for r in rs])
        d = np.array([r["diff"] for r in rs])
        label = ", ".join(f"{k}={v}" for k, v in zip(varying, key)) or None
        (line,) = ax.plot(t, d, label=label)
        ax.fill_between(
            t,
            [r["lo"] for r in rs],
            [r["hi"] for r in rs],
            color=line.get_color(),
            alpha=0.25,
            linewidth=0,
        )
        u = Z95 * np.array([r["unpaired_se"] for r in rs])
        for edge in (d - u, d + u):
            ax.plot(t, edge, color=line.get_color(), ls=":", lw=0.8)
    ax.axhline(0, color="k", lw=0.6)
    a, b, n = rows[0]["a"], rows[0]["b"], rows[0]["n"]
    ax.set_xlabel("number of measurements T")
    ax.set_ylabel(f"full recovery, {a} - {b}")
    ax.grid(alpha=0.3)
    if len(cells) > 1:
        ax.legend(fontsize=7, loc="best")
    ax.set_title(
        f"{title} paired difference, {n} trials: 95% interval paired (band), "
        "unpaired (dotted)".strip(),
        fontsize=9,
    )
    fig.tight_layout()
    _save(fig, base)
