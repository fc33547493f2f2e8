"""Figures (matplotlib, headless)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def recovery_figure(curves: dict[str, tuple[np.ndarray, np.ndarray]], title: str, path: str,
                    J: int | None = None):
    """Mean full-recovery rate with a standard-error band, one line per label.

    With J given, a top axis shows time T/J."""
    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=120)
    for label, (mean, se) in curves.items():
        t = np.arange(1, len(mean) + 1)
        (line,) = ax.plot(t, mean, label=label)
        ax.fill_between(t, np.clip(mean - se, 0, 1), np.clip(mean + se, 0, 1),
                        color=line.get_color(), alpha=0.25, linewidth=0)
    ax.set_xlabel("number of measurements T")
    ax.set_ylabel("full recovery rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    if J:
        top = ax.secondary_xaxis("top", functions=(lambda t: t / J, lambda u: u * J))
        top.set_xlabel("time T/J", fontsize=9)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
