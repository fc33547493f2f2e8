"""The simulator against model §10's independent NumPy loop (`nats_jax/numpy_loop.py`):
the mean full-recovery curve of one NATS cell agrees within 3 standard errors of the
difference at every checked T (different random streams, so trial for trial they
differ; the curves estimate the same expectation)."""

import numpy as np
import pytest

from nats_jax import config
from nats_jax.numpy_loop import run_trial
from nats_jax.runner import run_cell

CELL = dict(n1=8, n2=8, k=3, J=2, T=48)
TRIALS = 200


@pytest.mark.slow
def test_mean_full_recovery_matches_the_numpy_loop():
    run = config.build(
        {"grid": {"n1": CELL["n1"], "n2": CELL["n2"]}, "k": CELL["k"], "J": CELL["J"],
         "T": CELL["T"], "trials": TRIALS}
    )  # fmt: skip
    sim = np.asarray(run_cell(run.spec, run.params, 0, TRIALS).records.full, float)
    rng = np.random.default_rng(0)
    ref = np.stack([run_trial(rng, **CELL) for _ in range(TRIALS)]).astype(float)
    ts = np.arange(7, CELL["T"], 8)  # T = 8, 16, ..., 48
    m1, m2 = sim.mean(0)[ts], ref.mean(0)[ts]
    se = np.sqrt(sim.var(0, ddof=1)[ts] / TRIALS + ref.var(0, ddof=1)[ts] / TRIALS)
    assert np.all(np.abs(m1 - m2) <= 3 * se + 1e-9), (m1, m2, se)
    assert m1[-1] > 0.5 and m1[0] < m1[-1]  # a cell where recovery moves, not all 0 or 1
