"""Multiruns through each launcher on a tiny grid, aggregation, and kill-then-resume."""

import importlib.util
import itertools
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from nats_jax import aggregate as agg
from nats_jax import store

ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")
TINY = ["T=10", "trials=3", "grid.n1=6", "grid.n2=5", "progress=false"]
SWEEP = ["k=1,2", "J=2,3", "noise.sigma2=0.005,0.02", "sim.J_max=3"]
AGG = "+hydra.callbacks.aggregate._target_=nats_jax.sweep.Aggregate"


def cmd(sweep_dir, *args):
    return [sys.executable, "-m", "nats_jax", "-m", *args, *TINY, f"hydra.sweep.dir={sweep_dir}"]


def run(sweep_dir, *args, timeout=600):
    r = subprocess.run(
        cmd(sweep_dir, *args), capture_output=True, text=True, env=ENV, timeout=timeout
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def check_sweep(sweep_dir):
    """Every cell of k x J x sigma2 present exactly once, aggregated into one table."""
    jobs = agg.load_jobs([str(sweep_dir)])
    cells = sorted((j["cell"]["k"], j["cell"]["J"], j["cell"]["sigma2"]) for j in jobs)
    assert cells == sorted(itertools.product([1, 2], [2, 3], [0.005, 0.02]))
    rows = agg.read_csv(str(sweep_dir / "table.csv"))
    assert len(rows) == 8 * 10
    assert (sweep_dir / "figure.png").exists()
    assert not list(sweep_dir.rglob(".tmp-*"))


def plugin(name):
    return importlib.util.find_spec(f"hydra_plugins.{name}") is not None


@pytest.fixture(scope="module")
def ray_cluster():
    """The address of one local Ray cluster (2 CPUs, started here, stopped after the
    module) that this module's Ray tests connect their sweeps to: starting a cluster is
    most of a small Ray sweep's time. Each sweep is its own Ray job (its own workers)."""
    ray = pytest.importorskip("ray")
    saved = {k: os.environ.get(k) for k in ("JAX_PLATFORMS", "MPLBACKEND")}
    os.environ.update(JAX_PLATFORMS="cpu", MPLBACKEND="Agg")  # the workers' environment
    try:
        ctx = ray.init(num_cpus=2, include_dashboard=False)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k)
            else:
                os.environ[k] = v
    yield ctx.address_info["gcs_address"]
    ray.shutdown()


def test_local_batched_launcher_matches_unbatched(tmp_path):
    """The default launcher batches the 8 cells into one program (J padded to 3); the
    arrays equal those of running the cells one by one."""
    r = run(tmp_path / "b", *SWEEP, AGG)
    assert "8 cells in 1 programs" in r.stdout + r.stderr
    check_sweep(tmp_path / "b")
    # No per-cell picture in a multirun (config key `figure`); aggregate draws them, and
    # the results are complete without them.
    assert not list((tmp_path / "b").rglob("recovery.png"))
    agg.aggregate([str(tmp_path / "b")], str(tmp_path / "b"), cell_figures=True)
    for i in range(8):
        assert (tmp_path / "b" / str(i) / "recovery.png").stat().st_size > 1000
        assert store.load_result(str(tmp_path / "b" / str(i)))["pictures"] == []
    run(tmp_path / "u", *SWEEP, "hydra.launcher.batch=false")
    for i in range(8):
        a = np.load(tmp_path / "b" / str(i) / "results.npz")
        b = np.load(tmp_path / "u" / str(i) / "results.npz")
        for key in ("full_recovery", "partial_recovery", "action", "time", "travel"):
            np.testing.assert_array_equal(a[key], b[key])


@pytest.mark.skipif(
    not plugin("hydra_joblib_launcher"),
    reason="hydra-joblib-launcher not installed (extra: nats_jax[joblib])",
)
def test_joblib_launcher(tmp_path):
    run(tmp_path, *SWEEP, AGG, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    check_sweep(tmp_path)


@pytest.mark.skipif(
    not plugin("hydra_joblib_launcher"),
    reason="hydra-joblib-launcher not installed (extra: nats_jax[joblib])",
)
def test_jax_settings_do_not_leak_between_jobs_of_one_worker(tmp_path):
    """One joblib worker runs a float64 job then a float32 job: each sets x64 itself."""
    run(tmp_path, "precision=float64,float32", "hydra/launcher=joblib", "hydra.launcher.n_jobs=1")
    dtypes = {}
    for i in range(2):
        r = np.load(tmp_path / str(i) / "results.npz")
        dtypes[i] = r["time"].dtype
    assert dtypes == {0: np.float64, 1: np.float32}


@pytest.mark.skipif(
    not plugin("hydra_submitit_launcher"),
    reason="hydra-submitit-launcher not installed (extra: nats_jax[submitit])",
)
def test_submitit_local_launcher(tmp_path):
    run(tmp_path, *SWEEP, AGG, "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10")
    check_sweep(tmp_path)


@pytest.mark.skipif(
    not plugin("hydra_ray_launcher"),
    reason="hydra-ray-launcher not installed (extra: nats_jax[ray])",
)
def test_ray_launcher_local_cluster(tmp_path, ray_cluster):
    """Hydra's Ray launcher (a task per cell) on the module's local Ray cluster (the
    launcher's default object store size is for a cluster it starts: null here)."""
    run(tmp_path, *SWEEP, AGG, "hydra/launcher=ray",
        f"hydra.launcher.ray.init.address='{ray_cluster}'",
        "+hydra.launcher.ray.init.object_store_memory=null", timeout=900)  # fmt: skip
    check_sweep(tmp_path)


def test_killed_sweep_resumes(tmp_path):
    """Kill a one-by-one multirun once its first cell is written (the next is running),
    then run it again: every cell ends present exactly once, complete cells are skipped,
    and no partial files remain."""
    args = ["k=1,2,3,4", "J=2", "trials=16", "T=24", "hydra.launcher.batch=false"]
    proc = subprocess.Popen(
        cmd(tmp_path, *args),
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 300
    while not (tmp_path / "0" / "summary.json").exists():
        assert proc.poll() is None and time.time() < deadline, "first cell never finished"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = [i for i in range(4) if (tmp_path / str(i) / "summary.json").exists()]
    assert 0 in done_before and len(done_before) < 4  # killed mid-sweep
    mtime0 = (tmp_path / "0" / "results.npz").stat().st_mtime_ns

    r = run(tmp_path, *args, AGG)
    assert r.stdout.count("skipped") == len(done_before)
    assert (tmp_path / "0" / "results.npz").stat().st_mtime_ns == mtime0  # not rerun
    jobs = agg.load_jobs([str(tmp_path)])  # raises on a cell present twice
    assert sorted(j["cell"]["k"] for j in jobs) == [1, 2, 3, 4]
    assert not list(tmp_path.rglob(".tmp-*"))

    # resume=false reruns everything.
    r = run(tmp_path, *args, "resume=false")
    assert "skipped" not in r.stdout
    assert (tmp_path / "0" / "results.npz").stat().st_mtime_ns != mtime0


# Two programs (one per policy), two cells each: the batched launcher's two groups.
GROUPED = ["policy=rnd,point", "noise.sigma2=0.005,0.02", "J=2", "k=1"]


def _same_arrays(a, b, cells=4):
    for i in range(cells):
        x = np.load(a / str(i) / "results.npz")
        y = np.load(b / str(i) / "results.npz")
        assert sorted(x.files) == sorted(y.files)
        for key in x.files:
            np.testing.assert_array_equal(x[key], y[key])


@pytest.fixture(scope="module")
def grouped_local(tmp_path_factory):
    """The local batched launcher's sweep of GROUPED (the reference arrays)."""
    d = tmp_path_factory.mktemp("grouped") / "local"
    r = run(d, *GROUPED)
    assert "4 cells in 2 programs" in r.stdout + r.stderr
    return d


@pytest.mark.skipif(importlib.util.find_spec("submitit") is None, reason="submitit missing")
def test_groups_dispatched_as_submitit_jobs(tmp_path, grouped_local):
    """hydra.launcher.dispatch=submitit (the local executor): one submitit job per group,
    each running the group's program and writing its cells: the local launcher's arrays;
    a rerun resumes (nothing pending, no job)."""
    args = [*GROUPED, "hydra.launcher.dispatch=submitit", "hydra.launcher.submitit_cluster=local",
            "+hydra.launcher.submitit_params.timeout_min=10"]  # fmt: skip
    r = run(tmp_path, *args)
    assert "4 pending cells in 2 units: 2 submitit jobs" in r.stdout + r.stderr
    assert len(list((tmp_path / ".submitit").glob("*/*_submitted.pkl"))) == 2
    _same_arrays(grouped_local, tmp_path)
    r = run(tmp_path, *args)
    assert "0 pending cells in 0 units" in r.stdout + r.stderr


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray missing")
def test_group_slices_dispatched_as_ray_tasks(tmp_path, grouped_local, ray_cluster):
    """hydra.launcher.dispatch=ray on a local Ray cluster (the module's, through
    hydra.launcher.ray_address), group_size=1: each slice of a group (here one cell) one
    Ray task; the local launcher's arrays."""
    r = run(tmp_path, *GROUPED, "hydra.launcher.dispatch=ray", "hydra.launcher.group_size=1",
            f"hydra.launcher.ray_address='{ray_cluster}'", timeout=900)  # fmt: skip
    assert "4 pending cells in 4 units: 4 Ray tasks" in r.stdout + r.stderr
    _same_arrays(grouped_local, tmp_path)


def test_bad_dispatch_is_refused(tmp_path):
    r = subprocess.run(cmd(tmp_path, "k=1,2", "hydra.launcher.dispatch=slurm"),
                       capture_output=True, text=True, env=ENV, timeout=300)  # fmt: skip
    assert r.returncode == 2
    assert "hydra.launcher.dispatch=slurm; allowed: local | ray | submitit" in r.stderr


@pytest.mark.skipif(not plugin("hydra_optuna_sweeper"), reason="extra: nats_jax[optuna]")
def test_tiny_optuna_study_through_the_batched_launcher(tmp_path):
    """experiment=tune_travel, 2 batches of 2 proposals: each batch one launch of the
    batched launcher (one program), every proposal's cell written, the app returning the
    objective (targets found within objective.at metres per agent, recomputed here by
    hand from results.npz) and Optuna's best value the best of them."""
    import yaml

    budget = 60.0
    r = run(tmp_path, "experiment=tune_travel", "k=2", "hydra.sweeper.n_trials=4",
            "hydra.sweeper.n_jobs=2", "hydra.sweeper.sampler.n_startup_trials=2",
            f"objective.at={budget}")  # fmt: skip
    out = r.stdout + r.stderr
    assert out.count("Launching 2 jobs locally (batched)") == 2
    assert out.count("2 cells in 1 programs") == 2
    values = []
    for job in sorted(p.parent for p in tmp_path.rglob("summary.json")):
        s = store.load_result(str(job))
        z = np.load(job / "results.npz")
        per_agent = z["travel"].mean(axis=-1)  # (trials, T) metres per agent
        by_hand = np.mean(
            [f[w][-1] if w.any() else 0.0 for f, w in zip(z["found"], per_agent <= budget)]
        )
        assert s["objective"] == pytest.approx(by_hand, abs=1e-12)
        values.append(by_hand)
    assert len(values) == 4
    best = yaml.safe_load((tmp_path / "optimization_results.yaml").read_text())
    assert best["best_value"] == pytest.approx(max(values), abs=1e-12)
    assert set(best["best_params"]) == {"reward.alpha", "reward.radius"}
