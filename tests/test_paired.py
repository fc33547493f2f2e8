"""aggregate's paired comparison (trial i of two policies sees the same world) against
a hand computation on a small table, and its refusal of cells that are not paired."""

import os

import numpy as np
import pytest

from nats_jax import aggregate as agg
from nats_jax import metrics, store

# full recovery (trials=4, T=3) of two policies on one cell, J = 2
A = np.array([[0, 1, 1], [0, 0, 1], [1, 1, 1], [0, 0, 0]], bool)
B = np.array([[0, 0, 1], [0, 0, 0], [0, 1, 1], [0, 0, 0]], bool)


def job(root, name, policy, full, seed=0, sigma2=0.005):
    path = os.path.join(root, name)
    os.makedirs(path)
    config = {"policy": {"name": policy}, "J": 2, "seed": seed, "trials": full.shape[0]}
    config["noise"] = {"sigma2": sigma2}
    summary = {
        "cell": {"policy": policy, "J": 2, "seed": seed, "trials": full.shape[0]},
        "config": config,
        "provenance": {"code": "test"},
    }
    np.savez(os.path.join(path, "results.npz"), full_recovery=full, partial_recovery=full * 1.0)
    store.save_summary(path, summary)
    return path


def test_paired_difference_by_hand(tmp_path):
    job(tmp_path, "a", "nats", A)
    job(tmp_path, "b", "rnd", B)
    job(tmp_path, "c", "ig", B)  # a third policy is left out of the pair
    per_t, per_time = agg.paired_rows(agg.load_jobs([str(tmp_path)]), "nats", "rnd")
    # d = A - B per trial: T=1 (0, 0, 1, 0), T=2 (1, 0, 0, 0), T=3 (0, 1, 0, 0): at each T
    # mean 1/4, sd sqrt((3 * 1/16 + 9/16) / 3) = 1/2, se 1/2 / sqrt(4) = 1/4.
    assert [r["T"] for r in per_t] == [1, 2, 3]
    for r in per_t:
        assert r["diff"] == pytest.approx(0.25) and r["se"] == pytest.approx(0.25)
        assert r["lo"] == pytest.approx(0.25 - 1.96 * 0.25, abs=1e-3)
        assert r["hi"] == pytest.approx(0.25 + 1.96 * 0.25, abs=1e-3)
        assert r["n"] == 4 and r["time"] == r["T"] / 2
    # unpaired at T=1: se_a = sd(1,0,0,0)/2 = 1/4, se_b = 0 -> 1/4; at T=2 se_a =
    # sd(1,0,1,0)/2 = sqrt(1/3)/2, se_b = sd(0,0,1,0)/2 = 1/4.
    assert per_t[0]["unpaired_se"] == pytest.approx(0.25)
    assert per_t[1]["unpaired_se"] == pytest.approx(np.sqrt(1 / 12 + 1 / 16))
    # restricted first T of full recovery: A (2, 3, 1, never -> 3), B (3, never -> 3, 2, 3);
    # in time T/J: A (1, 1.5, 0.5, 1.5), B (1.5, 1.5, 1, 1.5); d = (-0.5, 0, -0.5, 0):
    # mean -1/4, sd sqrt(4 / 16 / 3), se that / 2.
    (t,) = per_time
    assert t["time_a"] == pytest.approx(1.125) and t["time_b"] == pytest.approx(1.375)
    assert t["diff"] == pytest.approx(-0.25)
    assert t["se"] == pytest.approx(np.sqrt(1 / 12) / 2)
    assert (t["recovered_a"], t["recovered_b"], t["T_max"]) == (3, 2, 3)
    # the area (mean over T) per trial: d = (1/3, 1/3, 1/3, 0), mean 1/4, deviations
    # (1/12, 1/12, 1/12, -1/4): sd sqrt((3/144 + 9/144) / 3) = 1/6, se 1/12; a bootstrap
    # over trials estimates the population sd / sqrt(n) = sqrt(1/48) / 2.
    assert t["area_a"] == pytest.approx(A.mean()) and t["area_b"] == pytest.approx(B.mean())
    assert t["area_diff"] == pytest.approx(0.25) and t["area_se"] == pytest.approx(1 / 12)
    assert t["area_boot_se"] == pytest.approx(np.sqrt(1 / 48) / 2, rel=0.1)


def test_paired_is_tighter_than_unpaired_when_trials_share_worlds():
    """Monte-Carlo: a per-trial difficulty shared by both policies (the same world) makes
    the paired SE much smaller than the unpaired one; the mean difference is the same."""
    rng = np.random.default_rng(0)
    hard = rng.random((400, 1))
    a = (rng.random((400, 50)) * 0.3 + hard < 0.8).astype(float)
    b = (rng.random((400, 50)) * 0.3 + hard < 0.7).astype(float)
    d = metrics.paired_difference(a, b)
    assert np.all(d["se"] < 0.75 * d["unpaired_se"])
    np.testing.assert_allclose(d["diff"], a.mean(0) - b.mean(0))
    area = metrics.paired_area(a, b)  # the bootstrap SE agrees with sd / sqrt(n)
    assert area["area_boot_se"] == pytest.approx(area["area_se"], rel=0.1)
    assert area["area_diff"] == pytest.approx(a.mean() - b.mean())


@pytest.mark.parametrize("what", ["seed", "trials"])
def test_paired_refuses_cells_that_are_not_the_same_worlds(tmp_path, what):
    job(tmp_path, "a", "nats", A)
    job(tmp_path, "b", "rnd", B[:3] if what == "trials" else B, seed=1 if what == "seed" else 0)
    jobs = agg.load_jobs([str(tmp_path)], allow_mixed=True)
    with pytest.raises(agg.AggregateError, match=what) as e:
        agg.paired_rows(jobs, "nats", "rnd")
    assert "\n" not in str(e.value)


def test_paired_writes_its_tables_and_figure(tmp_path):
    for s2 in (0.005, 0.01):
        job(tmp_path, f"a{s2}", "nats", A, sigma2=s2)
        job(tmp_path, f"b{s2}", "rnd", B, sigma2=s2)
    info = agg.aggregate([str(tmp_path)], str(tmp_path / "out"), paired=("nats", "rnd"))
    rows = agg.read_csv(info["paired"])
    assert len(rows) == 2 * 3 and {r["sigma2"] for r in rows} == {0.005, 0.01}
    assert len(agg.read_csv(str(tmp_path / "out" / "paired_time.csv"))) == 2
    assert (tmp_path / "out" / "paired.png").stat().st_size > 1000
    with pytest.raises(agg.AggregateError, match="no cell has results of both"):
        agg.paired_rows(agg.load_jobs([str(tmp_path)]), "nats", "ig")
