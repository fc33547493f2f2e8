"""The plain NumPy NATS loop of model §10: one trial, one event at a time, no JAX.

It is the benchmark's baseline (`python -m nats_jax.bench` reports the JAX program's
decisions per second against it, measured in the same run) and an independent
implementation of model §2-4, 6 and 8 for the default model (async, latency 0, no
drops, alpha 0, binarized samples, one-sided noise). Only the static action table
comes from `world`.
"""

from __future__ import annotations

import numpy as np

from nats_jax.world import fov_table, make_grid


def run_trial(
    rng: np.random.Generator,
    n1=16,
    n2=16,
    k=5,
    J=4,
    T=128,
    sigma2=0.005,
    band_scale=(1.0, 4.0, 9.0),
    mu_s=1.0,
    a=0.1,
    b=1.0,
    gamma0=1e8,
    em_iters=30,
    jitter=0.5,
) -> np.ndarray:
    """Full recovery (bool (T,)) after each measurement of one NATS trial."""
    M = n1 * n2
    tab = fov_table(make_grid(n1, n2))
    band_var = sigma2 * np.asarray(band_scale, float)
    slot_var = band_var[tab.band]
    beta = np.zeros(M)
    beta[rng.choice(M, k, replace=False)] = mu_s
    prec, hy = np.zeros(M), np.zeros(M)

    def posterior():
        gamma = np.full(M, gamma0)
        for _ in range(em_iters):
            var = 1.0 / (1.0 / gamma + prec)
            mu = var * hy
            gamma = (var + mu**2 + 2 * b) / (1 + 2 * a)
        var = 1.0 / (1.0 / gamma + prec)
        return var * hy, var, gamma

    def decide():
        mu, var, gamma = posterior()
        bt = np.maximum(mu + np.sqrt(var) * rng.normal(size=M), 0.0)
        bt = np.where(bt > bt.max() / 2, mu_s, 0.0)
        P = 1.0 / gamma + prec
        c, s = np.where(tab.valid, tab.cells, 0), slot_var
        w = 1.0 / s
        d = (
            (bt[c] - (hy[c] + bt[c] * w) / (P[c] + w)) ** 2
            + w / (P[c] + w) ** 2
            - (bt[c] - hy[c] / P[c]) ** 2
        )
        L = np.sum((bt - mu) ** 2) + np.where(tab.valid, d, 0.0).sum(axis=1)
        return int(np.argmin(np.where(tab.any_valid, L, np.inf)))

    def duration():
        return 1.0 + jitter * rng.uniform(-1.0, 1.0)

    action = [decide() for _ in range(J)]
    finish = np.array([duration() for _ in range(J)])
    started, full = J, np.zeros(T, bool)
    for t in range(T):
        i = int(np.argmin(finish))
        now = finish[i]
        ok = tab.valid[action[i]]
        cells, s = tab.cells[action[i]][ok], slot_var[action[i]][ok]
        n = np.abs(rng.normal(size=cells.size)) * np.sqrt(s)
        y = np.clip(beta[cells] + np.where(beta[cells] > 0, -n, n), 0.0, mu_s)
        np.add.at(prec, cells, 1.0 / s)
        np.add.at(hy, cells, y / s)
        mu = posterior()[0]
        full[t] = np.array_equal((mu > mu.max() / 2) & (mu.max() > 0), beta > 0)
        if started < T:
            action[i], finish[i] = decide(), now + duration()
            started += 1
        else:
            finish[i] = np.inf
    return full
