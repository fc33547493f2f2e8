"""The `nats-sim` Hydra app end to end on tiny cells, and every bad input of the contract.

The contract's command runs the real CLI (a subprocess); the other cells run the app in
process (the `sim` fixture), which composes the same config and calls the same
`app.run`."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")


def nats_sim(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "nats_jax", *args],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd,
        timeout=600,
    )


def test_issue_command(tmp_path):
    """The exact command of the interface contract (40 trials, T = 128 on 12 x 10)."""
    out = tmp_path / "OUT"
    r = nats_sim(
        "k=3", "J=3", "grid.n1=12", "grid.n2=10", "noise.sigma2=0.01", f"hydra.run.dir={out}"
    )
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
    np.testing.assert_allclose(
        summary["full_recovery_at"]["96"], res["full_recovery"][:, 95].mean()
    )
    png = (out / "recovery.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert "mean full recovery" in r.stdout


def test_tiny_cell_sync_float64(tmp_path, sim, x64):
    out = tmp_path / "o"
    sim(
        "k=1",
        "J=2",
        "T=10",
        "trials=3",
        "grid.n1=5",
        "grid.n2=4",
        "sim.mode=sync",
        "precision=float64",
        "progress=false",
        out=out,
    )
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
def test_bad_input(tmp_path, sim, capsys, args, key):
    """Refused with exit code 2 and one line (the real CLI's exit codes and stderr:
    test_reliability.test_cli_bad_input_one_line_exit_2_no_files)."""
    out = tmp_path / "o"
    with pytest.raises(SystemExit) as e:
        sim(*args, out=out)
    assert e.value.code == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err  # one line, no traceback
    value = args[0].split("=", 1)[1]
    assert f"{key}=" in lines[0] and value.lstrip("-") in lines[0] and "allowed" in lines[0]
    assert not (out / "results.npz").exists()


def test_field_cell_terrain_fitted_noise_render(tmp_path, sim):
    """A tiny field cell: generated terrain, noise fitted from the shipped samples, travel
    timing, alpha = 1, render=true: the band variances are those of the fit, and the
    episode animation and final frame are valid files."""
    from nats_jax import noise_model

    out = tmp_path / "o"
    sim(
        "grid.n1=5",
        "grid.n2=4",
        "grid.cell_size=30",
        "terrain.kind=generated",
        "terrain.fine_size=10",
        "noise=fitted",
        "noise.samples=data/detector_samples_field.csv",
        "k=1",
        "J=2",
        "T=10",
        "trials=3",
        "reward.alpha=1",
        "sim.speed=1",
        "sim.sense_time=10",
        "render=true",
        "progress=false",
        out=out,
    )
    summary = json.loads((out / "summary.json").read_text())
    d, c = noise_model.load_samples(
        os.path.join(os.path.dirname(__file__), "..", "data", "detector_samples_field.csv")
    )
    params, _ = noise_model.fit(d, c)
    np.testing.assert_allclose(
        summary["band_variances"], noise_model.band_variances(params, 30.0), rtol=1e-4
    )
    assert (out / "episode.gif").read_bytes()[:4] == b"GIF8"
    assert (out / "episode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "noise_fit.png").stat().st_size > 5000
    res = np.load(out / "results.npz")
    # Travel timing: a task lasts sense_time * (1 +- jitter) + metres / speed >= 5.
    assert np.all(np.diff(res["time"], axis=1) >= 0) and np.all(res["time"][:, 0] >= 5)


def test_summary_is_a_function_of_the_result(tmp_path, sim, compose):
    """`app.summarize` (no I/O) gives the summary.json and results.npz the run wrote, from
    the cell's result alone (timings and provenance are recorded as given)."""
    from omegaconf import OmegaConf

    from nats_jax import app, config, runner, store

    args = ("k=1", "J=2", "T=10", "trials=3", "grid.n1=5", "grid.n2=4", "progress=false")
    sim(*args, out=tmp_path)
    cfg = compose(*args)
    run = config.build(cfg)
    res = runner.run_cell(run.spec, run.params, run.seed, run.trials)
    summary, arrays = app.summarize(
        run, res, OmegaConf.to_container(cfg, resolve=True), wall_s=1.0, provenance={}
    )
    assert summary["wall_s"] == 1.0 and summary["provenance"] == {}
    # the digest is store.save_summary's, over the bytes written (checked, not compared)
    timing = {"decisions_per_s", "compile_s", "run_s", "wall_s", "provenance", "digest"}
    written = json.loads((tmp_path / "summary.json").read_text())
    assert store.check_digest(str(tmp_path), written) is None
    summary = json.loads(json.dumps(summary, default=store._plain))
    assert {k: v for k, v in summary.items() if k not in timing} == {
        k: v for k, v in written.items() if k not in timing
    }
    with np.load(tmp_path / "results.npz") as r:
        assert set(r.files) == set(arrays)
        for name, a in arrays.items():
            np.testing.assert_array_equal(r[name], a)
