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


# ---------------------------------------------------------------- one line for the rest

TINY = ["T=8", "trials=2", "grid.n1=4", "grid.n2=3", "k=1", "J=2", "progress=false"]
RESULT_FILES = {"results.npz", "summary.json", "recovery.png"}


def one_line(r) -> str:
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


@pytest.mark.parametrize(
    "override,why",
    [("k=[1,2", "no viable alternative"), ('a.b="x', "token recognition error"), ("k", "EQUAL")],
)
def test_override_grammar_error_one_line_exit_2(tmp_path, override, why):
    """An override Hydra's grammar cannot read got Hydra's three lines and exit 1."""
    line = one_line(nats_sim(override, f"hydra.run.dir={tmp_path / 'o'}"))
    assert line.startswith(f"nats-sim: error: invalid override {override!r}: ") and why in line
    assert not (tmp_path / "o").exists()


def nats_sim_limited(limit: int, *args):
    """nats-sim under a file-size limit of `limit` bytes (`ulimit -f`; Python ignores
    SIGXFSZ, so a write past it fails with OSError 27, File too large). A child Python
    sets the limit and becomes nats-sim (a preexec_fn would run Python in a fork of this
    multithreaded process)."""
    become = (
        "import os, resource, sys; n = int(sys.argv[1]); "
        "resource.setrlimit(resource.RLIMIT_FSIZE, (n, n)); "
        "os.execv(sys.executable, [sys.executable, '-m', 'nats_jax', *sys.argv[2:]])"
    )
    return subprocess.run(
        [sys.executable, "-c", become, str(limit), *args],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=600,
    )


def test_file_size_limit_at_start_one_line(tmp_path):
    """Hydra's own first file (.hydra/config.yaml, 1.3 kB) past the limit: a traceback
    from Hydra's handler, exit 1. Now one line naming the file and the limit."""
    out = tmp_path / "o"
    line = one_line(nats_sim_limited(1000, *TINY, f"hydra.run.dir={out}"))
    assert f"cannot write {out}/.hydra/config.yaml: [Errno 27] File too large" in line
    assert "ulimit -f, is 1000 bytes" in line
    assert not RESULT_FILES & set(os.listdir(out))


def test_file_size_limit_while_writing_one_line_nothing_kept(tmp_path):
    """The limit lets Hydra's files and results.npz through but not recovery.png (30
    kB): one line naming the limit, exit 2, no result files. A compilation-cache entry
    past the limit is one more line at most (test_reliability: JAX warned in two lines
    per program)."""
    import matplotlib.font_manager  # noqa: F401  (its font cache, built here if absent)

    out = tmp_path / "o"
    r = nats_sim_limited(16_000, *TINY, f"hydra.run.dir={out}")
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    *cache, line = lines
    assert line.startswith(f"nats-sim: error: cannot write the result in {out}: ")
    assert "[Errno 27] File too large (the file-size limit, ulimit -f, is 16000 bytes)" in line
    assert len(cache) <= 1 and all("cannot write the compilation cache" in c for c in cache)
    assert not RESULT_FILES & set(os.listdir(out))
    assert not [f for f in os.listdir(out) if f.startswith(".tmp")]
    # The provenance's `git status` takes no index lock (the limit killed git holding it).
    repo = os.path.join(os.path.dirname(__file__), "..")
    git = subprocess.run(
        ["git", "-C", repo, "rev-parse", "--absolute-git-dir"], capture_output=True, text=True
    )
    if git.returncode == 0:
        assert not os.path.exists(os.path.join(git.stdout.strip(), "index.lock"))


def test_stop_with_stderr_a_closed_pipe(tmp_path):
    """`nats-sim ... 2>&1 | head` with head gone, then SIGTERM: the handler's one line
    failed to write, its thread died and the run went on to write its results (exit 1
    eleven seconds later). Now it stops at once (exit 143), with no result files."""
    import signal
    import time

    out = tmp_path / "run"
    args = ["T=4000", "trials=64", "grid.n1=6", "grid.n2=6", "k=1", "J=2", "progress=false"]
    p = subprocess.Popen(
        [sys.executable, "-m", "nats_jax", *args, f"hydra.run.dir={out}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=ENV,
    )  # fmt: skip
    p.stdout.close()  # the reader is gone: every write to stdout or stderr fails (EPIPE)
    try:
        deadline = time.monotonic() + 120
        while not (out / ".lock").exists() and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        time.sleep(1)  # compiling or running the cell
        assert p.poll() is None, p.returncode
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=60)
        assert time.monotonic() - t0 < 5 and p.returncode == 143, p.returncode
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert not RESULT_FILES & set(os.listdir(out))
    assert not [f for f in os.listdir(out) if f.startswith(".tmp")]


def bench(*args):
    return subprocess.run(
        [sys.executable, "-m", "nats_jax.bench", *args],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=600,
    )


@pytest.mark.parametrize(
    "args,says",
    [
        (["--trials", "-5"], "argument --trials: '-5'; allowed: an integer >= 1"),
        (["--repeats", "0"], "argument --repeats: '0'; allowed: an integer >= 1"),
        (["k=[1,2"], "invalid override 'k=[1,2'"),
        (["k=abc"], "invalid config: k='abc'; allowed: an integer"),
        (["nokey=1"], "Could not override 'nokey'"),
        (["trials=5"], "trials=5: set the trials with --trials N"),
    ],
)
def test_bench_bad_arguments_one_line(args, says):
    """`python -m nats_jax.bench --trials -5` ran into a 20-line ConfigError traceback
    (--repeats 0 and --numpy -3 ran, timing nothing; `trials=5` was replaced silently
    by --trials). Now one line, exit 2, before any work."""
    line = one_line(bench(*args))
    assert line.startswith("python -m nats_jax.bench: error: ") and says in line
