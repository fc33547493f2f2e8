"""Figure of experiment spats_region: full recovery against T and T/J, one panel per k,
a line per (policy, J).  python sweeps/spats_region_plot.py [multirun/spats_region]"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

root = sys.argv[1] if len(sys.argv) > 1 else "multirun/spats_region"
d = pd.read_csv(f"{root}/table.csv")
ks = sorted(d.k.unique())
fig, axes = plt.subplots(2, len(ks), figsize=(5 * len(ks), 7), sharey=True, squeeze=False)
styles = {"nats": "-", "rnd": ":"}
for c, k in enumerate(ks):
    for (policy, J), g in d[d.k == k].groupby(["policy", "J"]):
        g = g.sort_values("T")
        color = plt.cm.viridis(list(sorted(d.J.unique())).index(J) / max(1, d.J.nunique() - 1))
        for r, x in enumerate((g["T"], g["T"] / J)):
            axes[r, c].plot(
                x, g["mean"], styles.get(policy, "-"), color=color, label=f"{policy} J={J}"
            )
    axes[0, c].set_title(f"k = {k}")
    axes[0, c].set_xlabel("measurements T")
    axes[1, c].set_xlabel("time T/J")
for ax in axes[:, 0]:
    ax.set_ylabel("full recovery")
axes[0, -1].legend(fontsize=8, ncol=2)
n = int(d["n"].iloc[0])
fig.suptitle(f"region sensing, 16 x 16, sigma2 = 1, mu_s = 16 ({n} trials per cell)")
fig.tight_layout()
fig.savefig(f"{root}/figure_by_k.png", dpi=100)
print(f"wrote {root}/figure_by_k.png")
