"""Nothing lost, nothing silently wrong: every bad input refused before any
work with one line, results complete or recomputed, atomic files, per-group writes of the
batched launcher, two processes on one sweep folder, aggregation of a bad cell."""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from nats_jax import aggregate as agg
from nats_jax import config, store

ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")
REPO = os.path.join(os.path.dirname(__file__), "..")
RESULT_FILES = {"results.npz", "summary.json", "recovery.png"}
TINY = ["T=8", "trials=2", "grid.n1=4", "grid.n2=3", "k=1", "J=2", "progress=false"]


@pytest.fixture(scope="session")
def build(compose):
    return lambda *overrides: config.build(compose(*overrides))


def refused(build, *overrides):
    with pytest.raises(config.ConfigError) as e:
        build(*overrides)
    assert "\n" not in str(e.value)
    return e.value


def nats_sim(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "nats_jax", *args],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd or REPO,
        timeout=600,
    )


def one_line_error(r):
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


# ---------------------------------------------------------------- inputs

BAD = [
    # Non-finite numbers (inf was accepted, NaN slipped past min()).
    (["noise.sigma2=inf"], "noise.sigma2"),
    (["mu_s=inf"], "mu_s"),
    (["sbl.gamma0=inf"], "sbl.gamma0"),
    (["reward.alpha=inf"], "reward.alpha"),
    (["grid.cell_size=inf"], "grid.cell_size"),
    (["sim.sense_time=inf"], "sim.sense_time"),
    (["sim.fail_rate=inf"], "sim.fail_rate"),
    (["sim.latency=inf"], "sim.latency"),
    (["sim.speed=inf"], "sim.speed"),
    (["noise.band_scale=[1,2,inf]"], "noise.band_scale"),
    (["noise.band_scale=[1,2,nan]"], "noise.band_scale"),
    (["mu_s=nan"], "mu_s"),
    (
        ["terrain.kind=generated", "grid.cell_size=10", "terrain.observer_height=inf"],
        "terrain.observer_height",
    ),
    (["reward.radius=inf"], "reward.radius"),
    # Integers beyond int32 or not integers (OverflowError / ValueError tracebacks).
    (["k=inf"], "k"),
    (["T=inf"], "T"),
    (["J=1e20", "T=1e20"], "J"),
    (["seed=1e20"], "seed"),
    (["sim.memory_mb=inf"], "sim.memory_mb"),
    (["k=1.5"], "k"),
    # Cells too big for memory, refused from the estimate before compiling.
    (["T=2000000000"], "sim.memory_mb"),
    (["grid.n1=100000", "grid.n2=100000"], "grid.n1"),
    (["trials=2000000000", "T=128"], "trials"),
    # Reporting keys, checked before the simulation (tracebacks after it before).
    (["report_T=[abc]"], "report_T"),
    (["report_T=5"], "report_T"),
    (["report_T=[0]"], "report_T"),
    (["report_T=[-1]"], "report_T"),
    (["report_T=[129]"], "report_T"),
    (["thresholds=[abc]"], "thresholds"),
    (["thresholds=0.5"], "thresholds"),
    (["thresholds=[2]"], "thresholds"),
    (["thresholds=[-1]"], "thresholds"),
    (["thresholds=[nan]"], "thresholds"),
    (["thresholds=[0]"], "thresholds"),
    (["aggregate.kind=nope"], "aggregate.kind"),
    (["estimate=sbl"], "estimate"),
    (["estimate=1"], "estimate"),
    (["aggregate.threshold=0.6"], "aggregate.threshold"),
    # Booleans and list elements of the right type.
    (["resume=maybe"], "resume"),
    (["progress=maybe"], "progress"),
    (["render=1"], "render"),
    (["sbl.binarize=yes"], "sbl.binarize"),
    (["sim.fail_times='5'"], "sim.fail_times"),
    (["sim.fail_times=[abc]"], "sim.fail_times"),
    (["sim.fail_times=[true]"], "sim.fail_times"),
    (["noise.band_scale=[1,2,abc]"], "noise.band_scale"),
    (["noise.sigma2='0.5'"], "noise.sigma2"),
]


@pytest.mark.parametrize("overrides,key", BAD, ids=[" ".join(o) for o, _ in BAD])
def test_bad_value_refused_in_validation(build, overrides, key):
    with pytest.raises(config.ConfigError) as e:
        build(*overrides)
    assert e.value.key == key and "allowed" in str(e.value) and "\n" not in str(e.value)


def _f(x):
    return float(np.asarray(x))


# Each accepted extreme, and what the built Run must then hold.
GOOD = [
    (["k=0"], lambda r: r.k == 0 and int(r.params.k) == 0),
    (["grid.n1=2", "grid.n2=2", "k=4"], lambda r: (r.spec.M, r.k) == (4, 4)),
    (
        ["J=16", "grid.n1=4", "grid.n2=4", "T=16"],
        lambda r: (r.J, r.spec.J, r.spec.T) == (16, 16, 16),
    ),
    (["noise.sigma2=1e-8"], lambda r: abs(_f(r.params.sigma2) - 1e-8) < 1e-14),
    (["noise.sigma2=10"], lambda r: _f(r.params.sigma2) == 10.0),
    (["precision=float64"], lambda r: r.precision == "float64"),
    (["report_T=[1,128]"], lambda r: r.report_T == [1, 128]),
    (["thresholds=[0.01,0.99]"], lambda r: r.thresholds == [0.01, 0.99]),
    (
        ["sim.fail_times=[1.5,null]"],
        lambda r: np.asarray(r.params.fail_times).tolist() == [1.5, np.inf],
    ),
    (["estimate=llr"], lambda r: r.spec.estimate == "llr"),
]


@pytest.mark.parametrize("overrides,holds", GOOD, ids=[" ".join(o) for o, _ in GOOD])
def test_valid_extremes_accepted(build, overrides, holds):
    """Accepted, and the Run carries the extreme value (not a default in its place)."""
    assert holds(build(*overrides))


# ---------------------------------------------------------------- sizes estimated before work


@pytest.mark.parametrize(
    "override,key,bound,field",
    [
        ("cast.simulations=100000000", "cast.simulations", "[1, 10000]", "cast_simulations"),
        ("cast.depth=100000", "cast.depth", "[1, 1000]", "cast_depth"),
        ("world.max_steps=100000", "world.max_steps", "[0, 100]", "max_steps"),
        ("sbl.em_iters=1000000000", "sbl.em_iters", "[0, 1000]", "em_iters"),
    ],
)
def test_static_sizes_have_upper_bounds(build, override, key, bound, field):
    """`cast.simulations=1e8` compiled for 3 minutes and was killed at 21.7 GB;
    `world.max_steps=100000` made no progress for 5 minutes. Each static size has an
    upper bound in the schema: one line naming the key, at once (nothing is built),
    from the CLI's config and from the Python API's Spec alike."""
    import nats_jax
    from nats_jax.types import Spec

    t = time.perf_counter()
    e = refused(build, "policy=cast" if key.startswith("cast") else "k=5", override)
    assert e.key == key and f"an integer in {bound}" in str(e)
    value = int(float(override.split("=")[1]))
    with pytest.raises(config.ConfigError, match=f"{key}={value}; allowed: an integer in"):
        nats_jax.make(Spec(policy="cast", motion="walk", **{field: value}))
    assert time.perf_counter() - t < 10


def test_search_tree_and_walk_are_in_the_estimates(build, monkeypatch):
    """The memory guard and sim.max_decisions saw neither CAST's search nor the walk.
    Now the memory of a trial counts mctx's tree (simulations + 1 nodes of the agent's
    statistics and branches, for every agent deciding at once) and the work of a
    decision its simulations and the walk's sub-steps: a cell that would not fit is
    refused before anything is compiled, in one line with the estimate."""
    from nats_jax.runner import bytes_per_trial, work_per_decision

    cells = "grid.n1=8 grid.n2=8 k=2 J=2 T=16 trials=2".split()
    run = build(*cells, "policy=cast", "cast.simulations=10000")
    base = build(*cells, "policy=cast", "cast.simulations=1", "cast.depth=1")
    M, isz, K = 64, 4, 16
    node = 2 * M * isz + 4 * (4 + K) + 4 * (5 + 6 * K)  # pyramid: running sums (M,) x 2
    grew = bytes_per_trial(run.spec, run.params) - bytes_per_trial(base.spec, base.params)
    assert abs(grew - 2 * 9999 * node) <= 2 * 9999 * 2 * isz  # the sums' dummy cell, if any
    work = work_per_decision(run.spec, run.params)
    assert work == {"grid.n1": 1, "sbl.em_iters": 1, "cast.simulations": 0.8125 * 10000}
    e = refused(build, *cells, "policy=cast", "cast.simulations=10000", "sim.memory_mb=10")
    assert e.key == "sim.memory_mb" and "what one trial of this cell needs" in str(e)
    e = refused(build, *cells, "policy=cast", "cast.simulations=10000", "trials=1000")
    assert e.key == "cast.simulations" and "1.6e+04 decisions of 8,125 each" in str(e)
    assert "about 14 minutes" in str(e)  # 1.6e4 x 8125 / 150,000 decisions/s
    monkeypatch.setattr(config, "available_mb", lambda: 1e9)  # the records fit
    walk = "world.motion=walk world.move_rate=1".split()
    e = refused(build, "T=20000", "trials=1000", *walk, "world.max_steps=100")
    assert e.key == "world.max_steps" and "decisions of 6 each" in str(e)
    build("T=20000", "trials=1000", *walk, "world.max_steps=3")  # 1.15 each: it fits
    e = refused(build, "T=10000", "trials=1000", "sbl.em_iters=1000")
    assert e.key == "sbl.em_iters" and "decisions of 33.3 each" in str(e)


def test_default_report_points_lie_within_T(compose):
    assert config.report_points(compose(), 128) == [32, 48, 64, 96, 128]
    assert config.report_points(compose(), 10) == [2, 4, 5, 8, 10]
    assert config.report_points(compose("report_T=[3]"), 10) == [3]


def test_degenerate_fitted_noise_refused_naming_the_samples_file(tmp_path, build):
    """Every confidence at mu_s: the likelihood has no finite maximum (sigma2 came out NaN
    and the run exited 0)."""
    path = tmp_path / "ones.csv"
    path.write_text("distance,confidence\n" + "".join(f"{d},1.0\n" for d in (5, 10, 20, 40)))
    with pytest.raises(config.ConfigError) as e:
        build("noise=fitted", f"noise.samples={path}")
    assert e.value.key == "noise.samples" and "ones.csv" in str(e.value)


@pytest.mark.parametrize(
    "name,content,why",
    [
        ("flat.npy", np.zeros(40), "2-D"),
        ("nan.npy", np.full((20, 20), np.nan), "non-finite"),
        ("heights.txt", "1 2 3", "extension"),
        ("junk.npy", b"not an npy file", "junk.npy"),
        ("small.npy", np.zeros((40, 40)), "grid"),  # 20 x 20 cells of 10 m, not 4 x 3
        ("folder", None, "file"),
    ],
)
def test_terrain_file_problems_are_one_line_config_errors(tmp_path, build, name, content, why):
    path = tmp_path / name
    if content is None:
        path.mkdir()
    elif isinstance(content, np.ndarray):
        np.save(path, content)
    else:
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(config.ConfigError) as e:
        build(
            "terrain.kind=file",
            f"terrain.path={path}",
            "grid.cell_size=10",
            "grid.n1=4",
            "grid.n2=3",
        )
    assert e.value.key == "terrain.path" and why in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "args,key",
    [
        (["k=inf"], "k"),
        (["report_T=[abc]"], "report_T"),
        (["resume=maybe"], "resume"),
        (["T=2000000000"], "sim.memory_mb"),
        (["grid.n1=100000", "grid.n2=100000"], "grid.n1"),
    ],
)
def test_cli_bad_input_one_line_exit_2_no_files(tmp_path, args, key):
    out = tmp_path / "o"
    line = one_line_error(nats_sim(*args, f"hydra.run.dir={out}"))
    assert f"{key}=" in line and "allowed" in line
    assert not set(os.listdir(out) if out.exists() else ()) & RESULT_FILES


def test_run_folder_that_is_a_file(tmp_path):
    (tmp_path / "f").write_text("")
    line = one_line_error(nats_sim(*TINY, f"hydra.run.dir={tmp_path / 'f' / 'run'}"))
    assert "is a file" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_run_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    line = one_line_error(nats_sim(*TINY, f"hydra.run.dir={ro / 'run'}"))
    assert "not writable" in line


def test_multirun_with_an_invalid_cell_refused_before_any_work(tmp_path):
    """Every cell is validated first; the sweep is refused with one line naming each bad
    cell, and nothing is compiled or written (the valid cells used to be computed)."""
    r = nats_sim("-m", "k=99,1,30", *TINY[:1], *TINY[1:4], *TINY[5:], f"hydra.sweep.dir={tmp_path}")
    line = one_line_error(r)
    assert "2 of 3 cells invalid" in line and "#0 (k=99" in line and "#2 (k=30" in line
    assert "batch" not in r.stdout + r.stderr
    assert not list(tmp_path.rglob("results.npz")) and not list(tmp_path.rglob("summary.json"))


# ---------------------------------------------------------------- results store


@pytest.fixture(scope="module")
def result(tmp_path_factory, sim):
    """The folder of a complete result of a tiny cell, written under umask 027."""
    out = tmp_path_factory.mktemp("result") / "run"
    old = os.umask(0o027)
    try:
        sim(*TINY, out=out)
    finally:
        os.umask(old)
    return out


def copy_of(result, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(result, dst)
    return dst


def test_complete_result_loads(result):
    summary = store.load_result(str(result))
    assert summary["full_recovery_at"].keys() == {"2", "3", "4", "6", "8"}  # T/4, 3T/8, ... T
    assert store.complete_result(str(result), summary["config"]) is not None


def truncate(p):
    p.write_bytes(p.read_bytes()[:200])


def wrong_shape(p):
    with np.load(p) as r:
        arrays = dict(r)
    arrays["time"] = arrays["time"][:1]
    np.savez(p, **arrays)


def _edit_summary(p, **fields):
    """summary.json with `fields` set (a None: the field removed)."""
    summary = json.loads(p.read_text())
    for k, v in fields.items():
        summary.pop(k, None) if v is None else summary.__setitem__(k, v)
    p.write_text(json.dumps(summary))


def missing_array(p):
    with np.load(p) as r:
        arrays = {k: v for k, v in r.items() if k != "travel"}
    np.savez(p, **arrays)


@pytest.mark.parametrize(
    "name,spoil,why",
    [
        ("results.npz", truncate, "unreadable"),
        ("results.npz", lambda p: p.write_bytes(b""), "unreadable"),
        ("results.npz", wrong_shape, "shape"),
        ("results.npz", missing_array, "travel"),
        ("results.npz", os.unlink, "unreadable"),
        ("summary.json", lambda p: p.write_text('{"cell": '), "summary.json"),
        ("summary.json", os.unlink, "partial"),
        ("recovery.png", os.unlink, "recovery.png"),
        ("summary.json", lambda p: _edit_summary(p, digest=None), "has no digest"),
        ("summary.json", lambda p: _edit_summary(p, digest="0" * 64), "disagree with the digest"),
    ],
    ids=[
        "truncated npz",
        "empty npz",
        "wrong shape",
        "missing array",
        "no npz",
        "bad summary",
        "no summary",
        "no picture",
        "no digest",
        "another digest",
    ],
)
def test_incomplete_result_is_not_complete(result, tmp_path, name, spoil, why):
    run = copy_of(result, tmp_path)
    config_ = json.loads((run / "summary.json").read_text())["config"]
    spoil(run / name)
    with pytest.raises(store.IncompleteResult, match=why) as e:
        store.load_result(str(run))
    assert str(run) in str(e.value) and "\n" not in str(e.value)
    assert store.complete_result(str(run), config_) is None


def test_resume_recomputes_a_truncated_result(result, tmp_path, sim, capsys):
    run = copy_of(result, tmp_path)
    truncate(run / "results.npz")
    sim(*TINY, out=run)
    assert "skipped" not in capsys.readouterr().out
    store.load_result(str(run))
    sim(*TINY, out=run)
    assert "skipped" in capsys.readouterr().out


def test_result_without_digest_is_recomputed_or_accepted_on_purpose(result, tmp_path, sim, capsys):
    """A summary.json whose digest was removed (or one written before digests) was
    trusted by a rerun (skipped) and by the aggregate. Now a rerun computes the cell
    again and the aggregate skips it by name; `python -m nats_jax.store --redigest`
    accepts such a result on purpose, and refuses one whose digest is another's."""
    run = copy_of(result, tmp_path)
    _edit_summary(run / "summary.json", digest=None)
    capsys.readouterr()
    with pytest.raises(agg.AggregateError, match="no job results"):
        agg.load_jobs([str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"skipped {run}: summary.json has no digest" in err[0]
    sim(*TINY, out=run)
    assert "skipped" not in capsys.readouterr().out
    assert store.load_result(str(run))["digest"]

    old = copy_of(result, tmp_path / "old")
    _edit_summary(old / "summary.json", digest=None)
    forged = copy_of(result, tmp_path / "forged")
    _edit_summary(forged / "summary.json", digest="0" * 64)
    with pytest.raises(SystemExit) as e:
        store.main(["--redigest", str(tmp_path / "old"), str(tmp_path / "forged")])
    assert e.value.code == 1
    out, err = capsys.readouterr()
    assert out.strip() == f"{old}: digest recorded"
    assert err.count("\n") == 1 and f"not accepted: {forged}: " in err and "disagree" in err
    assert store.load_result(str(old))["digest"]  # checked against its files
    assert len(agg.load_jobs([str(tmp_path / "old")])) == 1


def test_file_modes_follow_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        store.save_json(str(tmp_path / "a.json"), {"x": 1})
        store.save_npz(str(tmp_path / "b.npz"), x=np.zeros(2))
        store.atomic(str(tmp_path / "c.png"), lambda tmp: open(tmp, "wb").write(b"png"))
    finally:
        os.umask(old)
    for name in ("a.json", "b.npz", "c.png"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o640


def test_result_modes_follow_the_umask(result):
    for name in ("results.npz", "summary.json", "recovery.png"):
        assert (result / name).stat().st_mode & 0o777 == 0o640  # was 0600 whatever the umask


def test_failed_write_leaves_no_file_and_no_temporary(tmp_path):
    def full_disk(tmp):
        open(tmp, "wb").write(b"half")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError):
        store.atomic(str(tmp_path / "recovery.png"), full_disk)
    assert os.listdir(tmp_path) == []


def test_compile_cache_that_cannot_be_written_warns_once_in_one_line(tmp_path, capsys):
    """An entry past the file-size limit (OSError 27): JAX warned in two lines for every
    program; now one line for the folder, and no entry or temporary is left."""
    import resource

    from jax._src import lru_cache

    from nats_jax import xla_cache

    assert xla_cache.install(str(tmp_path))
    cache = lru_cache.LRUCache(str(tmp_path), max_size=-1)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, hard))  # Python ignores SIGXFSZ
    try:
        for key in ("a", "b"):
            cache.put(key, b"x" * 10_000)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        f"nats_jax: warning: cannot write the compilation cache {tmp_path} ([Errno 27] File "
        f"too large); programs compile again in the next run"
    )
    assert cache.get("a") is None and not [f for f in os.listdir(tmp_path) if "a" in f]
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")]


def test_full_disk_while_writing_fails_in_one_line_and_keeps_nothing(
    result, tmp_path, compose, monkeypatch, capsys
):
    """The picture fails to write (the disk fills up) after results.npz is in place: the
    run exits 2 with one line and the folder holds no result files, not even the earlier
    summary (it is removed first: summary.json is the commit marker)."""
    from nats_jax import app, plots

    run = copy_of(result, tmp_path)

    def no_space(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(plots, "recovery_figure", no_space)
    with pytest.raises(SystemExit) as e:
        app.run(compose(*TINY, "resume=false"), str(run))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left" in err[0]
    assert not set(os.listdir(run)) & RESULT_FILES
    assert not list(run.glob(".tmp-*"))


def test_stale_temporaries_removed(tmp_path):
    (tmp_path / ".tmp-x-results.npz").write_bytes(b"")
    (tmp_path / ".tmp-episode").mkdir()
    (tmp_path / "summary.json").write_text("{}")
    assert store.remove_stale_temporaries(str(tmp_path)) == 2
    assert os.listdir(tmp_path) == ["summary.json"]


HOLD = (
    "import sys, time; from nats_jax import store; store.lock(sys.argv[1]); "
    "print('held', flush=True); time.sleep(600)"
)


def test_lock_held_by_a_live_process_and_released_when_it_dies(tmp_path):
    """The folder lock is an flock: another live process holds it; once that process is
    killed (however hard), the lock is free: a lock is never stale."""
    p = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=ENV
    )
    try:
        assert p.stdout.readline().strip() == "held"
        assert not store.lock(str(tmp_path), wait=False)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    assert store.lock(str(tmp_path), wait=False)
    assert store.lock(str(tmp_path), wait=False)  # this process: counted
    store.unlock(str(tmp_path))
    store.unlock(str(tmp_path))
    assert str(tmp_path) not in store._HELD


# ---------------------------------------------------------------- sweeps

SWEEP = ["T=8", "trials=2", "grid.n1=4", "grid.n2=3", "progress=false", "J=2", "k=1,2,3"]


def test_batched_launcher_writes_each_group_when_it_finishes(tmp_path):
    """Two groups (two policies that cannot share a program: point acts on a table of its
    own): killed once the first group's cells are on disk, while the second is still to
    come; those cells are complete (they used to be written only after every group had
    run, so such a kill left none)."""
    # One compile thread and no persistent compilation cache: the second group compiles
    # (seconds) only after the first is written, so the kill lands between the groups
    # (compiled ahead or loaded from the cache, the tiny point group can finish within one
    # poll; cell writes take milliseconds).
    args = ["-m", *SWEEP, "policy=nats,point", f"hydra.sweep.dir={tmp_path}",
            "hydra.launcher.compile_workers=1"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "nats_jax", *args],
        env=dict(ENV, NATS_JAX_COMPILE_CACHE="off"),
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    # Jobs run k (outer) by policy (inner): nats's cells, one program, are 0, 2 and 4.
    first = [tmp_path / str(i) for i in (0, 2, 4)]
    deadline = time.time() + 300
    while not all((d / "summary.json").exists() for d in first):
        assert proc.poll() is None and time.time() < deadline, "first group never written"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    for d in first:
        store.load_result(str(d))
        assert "- policy=nats" in (d / ".hydra" / "overrides.yaml").read_text()
    assert not all((tmp_path / str(i) / "summary.json").exists() for i in (1, 3, 5))


@pytest.mark.parametrize("batched", [True, False], ids=["batched", "one by one"])
def test_two_processes_on_one_sweep_folder(tmp_path, batched):
    """Two identical multiruns into one folder at once: neither crashes, each cell is
    computed once (by one of them), and both end with every cell complete."""
    args = [
        sys.executable,
        "-m",
        "nats_jax",
        "-m",
        *SWEEP,
        f"hydra.sweep.dir={tmp_path}",
        f"hydra.launcher.batch={str(batched).lower()}",
    ]
    procs = [
        subprocess.Popen(
            args, env=ENV, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    stdout = "".join(out for out, _ in outs)
    assert stdout.count("decisions/s after compile") == 3  # one summary per computed cell
    assert stdout.count("skipped") == 3
    for i in range(3):
        store.load_result(str(tmp_path / str(i)))
    assert not list(tmp_path.rglob(".tmp-*"))


# ---------------------------------------------------------------- aggregation


def test_aggregate_skips_a_bad_cell_with_one_line(result, tmp_path, capsys):
    good = tmp_path / "sweep" / "0"
    shutil.copytree(result, good)
    bad = tmp_path / "sweep" / "1"
    shutil.copytree(result, bad)
    (bad / "results.npz").write_bytes(b"")
    partial = tmp_path / "sweep" / "2"
    shutil.copytree(result, partial)
    (partial / "summary.json").unlink()
    info = agg.aggregate([str(tmp_path / "sweep")], str(tmp_path / "out"))
    assert info["jobs"] == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
    assert f"skipped {bad}: results.npz is unreadable" in err[0]
    assert f"skipped {partial}: partial result: no summary.json" in err[1]
