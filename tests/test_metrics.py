"""Recovery metrics (model §8) on hand-made arrays."""

import numpy as np

from nats_jax import metrics


def test_time_to_threshold_and_band():
    full = np.array([[0, 0, 1, 1], [0, 1, 1, 1], [0, 0, 0, 1], [0, 0, 0, 0]], bool)
    r = metrics.time_to_threshold(full, 0.5, J=2)
    # Means 0, .25, .5, .75: the first strictly above 0.5 is T = 4 (time T/J = 2).
    mean, se = metrics.mean_se(full)
    np.testing.assert_allclose(mean, [0, 0.25, 0.5, 0.75])
    assert r["T"] == 4 and r["time"] == 2.0
    assert r["T_early"] == next(t + 1 for t in range(4) if mean[t] + se[t] > 0.5)
    assert r["T_late"] is None  # mean - se never exceeds 0.5
    assert metrics.time_to_threshold(full, 0.9, J=2)["T"] is None


def test_travel_until_recovery():
    full = np.array([[0, 1, 1], [0, 0, 1], [0, 0, 0]], bool)
    travel = np.zeros((3, 3, 2))
    travel[0] = [[0, 0], [10, 20], [30, 40]]  # recovered at t=2: mean over agents 15
    travel[1] = [[5, 5], [10, 10], [20, 40]]  # recovered at t=3: 30
    travel[2] = 99.0  # never recovered: left out
    r = metrics.travel_until_recovery(full, travel)
    assert r["found"] == 2 and r["trials"] == 3
    assert r["mean"] == 22.5
    np.testing.assert_allclose(r["se"], np.std([15, 30], ddof=1) / np.sqrt(2))


def test_found_by_budget():
    found = np.array([[0, 1, 1, 2], [1, 1, 2, 3]])
    travel = np.array(
        [[[0, 0], [10, 10], [20, 20], [30, 30]], [[5, 5], [50, 50], [60, 60], [70, 70]]], float
    )
    mean, se = metrics.found_by_budget(found, travel, [0, 4, 10, 25, 100])
    # trial 0: b=0 -> found[0]=0, 4 -> 0, 10 -> 1, 25 -> 1, 100 -> 2
    # trial 1: b=0 -> nothing within budget = 0, 4 -> 0, 10 -> 1, 25 -> 1, 100 -> 3
    np.testing.assert_allclose(mean, [0, 0, 1, 1, 2.5])
