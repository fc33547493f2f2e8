"""The `nats-sim` Hydra app end to end on tiny cells, and every bad input of the contract."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")


def nats_sim(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "nats_jax", *args], capture_output=True,
                          text=True, env=ENV, cwd=cwd, timeout=600)


def test_issue_command(tmp_path):
    """The exact command of the interface contract (40 trials, T = 128 on 12 x 10)."""
    out = tmp_path / "OUT"
    r = nats_sim("k=3", "J=3", "grid.n1=12", "grid.n2=10", "noise.sigma2=0.01",
                 f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr
    res = np.load(out / "results.npz")
    assert res["full_recovery"].dtype == bool and res["full_recovery"].shape == (40, 128)
    assert res["partial_recovery"].dtype.kind == "f"
    assert res["partial_recovery"].shape == (40, 128)
    assert np.all((res["partial_recovery"] >= 0) & (res["partial_recovery"] <= 1))
    # Full recovery means every cell right.
    np.testing.assert_array_equal(res["full_recovery"], res["partial_recovery"] == 1.0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cell"]["k"] == 3 and summary["cell"]["J"] == 3
    assert summary["cell"]["grid"] == [12, 10]
    assert summary["decisions_per_s"] > 0 and summary["compile_s"] > 0
    # The summary's curve is the mean of the stored per-trial array.
    np.testing.assert_allclose(summary["full_recovery_at"]["96"],
                               res["full_recovery"][:, 95].mean())
    png = (out / "recovery.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert "mean full recovery" in r.stdout


def test_tiny_cell_sync_float64(tmp_path):
    out = tmp_path / "o"
    r = nats_sim("k=1", "J=2", "T=10", "trials=3", "grid.n1=5", "grid.n2=4", "sim.mode=sync",
                 "precision=float64", "progress=false", f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr
    res = np.load(out / "results.npz")
    assert res["full_recovery"].shape == (3, 10)
    assert res["partial_recovery"].dtype == np.float64
    # Sync rounds: two completions per round, times grouped in pairs of rounds.
    t = res["time"]
    assert np.all(t[:, 2:4].min(axis=1) > t[:, 0:2].max(axis=1))


BAD = [
    (["k=-1"], "k"),
    (["k=257"], "k"),  # M = 256 on the default grid
    (["J=0"], "J"),
    (["T=3"], "T"),  # T < J = 4
    (["trials=0"], "trials"),
    (["noise.sigma2=0"], "noise.sigma2"),
    (["noise.sigma2=-0.1"], "noise.sigma2"),
    (["grid.n1=1", "grid.n2=1"], "grid.n1"),
    (["policy=nope"], "policy"),
    (["sim.jitter=1.0"], "sim.jitter"),
    (["sim.jitter=-0.1"], "sim.jitter"),
    (["reward.radius=-5"], "reward.radius"),
]


@pytest.mark.parametrize("args,key", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input(tmp_path, args, key):
    out = tmp_path / "o"
    r = nats_sim(*args, f"hydra.run.dir={out}")
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr  # one line, no traceback
    value = args[0].split("=", 1)[1]
    assert f"{key}=" in lines[0] and value.lstrip("-") in lines[0] and "allowed" in lines[0]
    assert "Traceback" not in r.stderr
    assert not (out / "results.npz").exists()


def test_field_cell_terrain_fitted_noise_render(tmp_path):
    """A tiny field cell: generated terrain, noise fitted from the shipped samples, travel
    timing, alpha = 1, render=true: the band variances are those of the fit, and the
    episode animation and final frame are valid files."""
    from nats_jax import noise_model

    out = tmp_path / "o"
    r = nats_sim("grid.n1=5", "grid.n2=4", "grid.cell_size=30", "terrain.kind=generated",
                 "terrain.fine_size=10", "noise=fitted",
                 "noise.samples=data/detector_samples_field.csv", "k=1", "J=2", "T=10",
                 "trials=3", "reward.alpha=1", "sim.speed=1", "sim.sense_time=10",
                 "render=true", "progress=false", f"hydra.run.dir={out}",
                 cwd=os.path.join(os.path.dirname(__file__), ".."))
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    d, c = noise_model.load_samples(os.path.join(os.path.dirname(__file__), "..", "data",
                                                 "detector_samples_field.csv"))
    params, _ = noise_model.fit(d, c)
    np.testing.assert_allclose(summary["band_variances"],
                               noise_model.band_variances(params, 30.0), rtol=1e-4)
    assert (out / "episode.gif").read_bytes()[:4] == b"GIF8"
    assert (out / "episode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "noise_fit.png").stat().st_size > 5000
    res = np.load(out / "results.npz")
    # Travel timing: a task lasts sense_time * (1 +- jitter) + metres / speed >= 5.
    assert np.all(np.diff(res["time"], axis=1) >= 0) and np.all(res["time"][:, 0] >= 5)
