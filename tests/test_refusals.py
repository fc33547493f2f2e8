"""Nothing silently wrong: results never replaced without a word, one-line
errors where tracebacks were, unknown keys refused, the compilation cache never left
truncated, and the messages of a bad input. Each test names the command it stands for."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from hydra_plugins.nats_jax_launcher.nats_local import collapse
from nats_jax import aggregate as agg
from nats_jax import app, config, store

ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")
REPO = os.path.join(os.path.dirname(__file__), "..")
RESULT_FILES = {"results.npz", "summary.json", "recovery.png"}
TINY = ["T=8", "trials=2", "grid.n1=4", "grid.n2=3", "k=1", "J=2", "progress=false"]


def nats_sim(*args, cwd=None, env=ENV):
    return subprocess.run(
        [sys.executable, "-m", "nats_jax", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd or REPO,
        timeout=600,
    )


def one_line(r_or_err, code=2):
    """The one stderr line of a refused command (a CompletedProcess, or stderr text)."""
    err = r_or_err if isinstance(r_or_err, str) else r_or_err.stderr
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    if not isinstance(r_or_err, str):
        assert r_or_err.returncode == code, err
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def snapshot(folder):
    """{relative path: (size, mtime_ns)} of every file under folder."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            st = os.stat(os.path.join(root, f))
            out[os.path.relpath(os.path.join(root, f), folder)] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="module")
def result(tmp_path_factory, sim):
    """A complete result of TINY (k=1)."""
    out = tmp_path_factory.mktemp("result") / "run"
    sim(*TINY, out=out)
    return out


def exits_2(sim, capsys, *args, out):
    with pytest.raises(SystemExit) as e:
        sim(*args, out=out)
    assert e.value.code == 2
    return one_line(capsys.readouterr().err)


# ---------------------------------------------------------------- results never replaced


def test_run_into_a_folder_with_another_configs_result_is_refused(result, tmp_path, sim, capsys):
    """`nats-sim k=2 ... hydra.run.dir=D` where D holds k=1's result: it used to be
    replaced; now refused, D unchanged. resume=false replaces it; the same config skips."""
    run = tmp_path / "run"
    shutil.copytree(result, run)
    before = snapshot(run)
    line = exits_2(sim, capsys, *TINY, "k=2", out=run)
    assert line == (
        f"nats-sim: error: the run folder {run} holds a complete result of another config "
        f"(k=1 there, 2 here); not replaced: resume=false replaces it, or choose another folder"
    )
    assert snapshot(run) == before
    assert sim(*TINY, out=run)["cell"]["k"] == 1  # same config: skipped as before
    assert "skipped" in capsys.readouterr().out
    assert sim(*TINY, "k=2", "resume=false", out=run)["cell"]["k"] == 2
    assert store.load_result(str(run))["cell"]["k"] == 2


@pytest.mark.subprocess
def test_sweeps_into_one_folder_and_folder_faults_refused_before_any_work(result, tmp_path):
    """`nats-sim -m k=1,2 ... hydra.sweep.dir=D` then `-m k=3,4 ... D`: the second used to
    replace cells 0 and 1; now the sweep is refused with one line naming both, nothing
    changed. In the same call: a cell whose results.npz is a folder (IsADirectoryError
    before) and one whose folder is not writable (PermissionError before)."""
    sweep = tmp_path / "sweep"
    for i in (0, 1):  # the first sweep's cells, k=1 in both (what `-m k=1,1` would write)
        shutil.copytree(result, sweep / str(i))
    (sweep / "2" / "results.npz").mkdir(parents=True)
    locked = os.geteuid() != 0  # root writes anywhere
    if locked:
        (sweep / "3").mkdir()
        (sweep / "3").chmod(0o555)
    before = snapshot(sweep)
    args = [a for a in TINY if not a.startswith("k=")]
    r = nats_sim("-m", "k=3,4,5,5", *args, f"hydra.sweep.dir={sweep}")
    line = one_line(r)
    assert line.startswith(f"nats-sim: error: {3 + locked} of 4 cells invalid, sweep not run: ")
    assert "#0 (k=3 " in line and "#1 (k=4 " in line
    assert "its folder holds a complete result of another config (k=1 there, 3 here)" in line
    assert "resume=false replaces it" in line
    assert (
        "#2 (k=5 T=8" in line and f"{sweep / '2' / 'results.npz'} is a folder, not a file" in line
    )
    if locked:
        assert f"{sweep / '3'} is not writable" in line
    assert "batch" not in r.stdout
    assert {k: v for k, v in snapshot(sweep).items() if "multirun.yaml" not in k} == before


def test_result_file_that_is_a_folder_single_run(tmp_path, sim, capsys):
    """`nats-sim ... hydra.run.dir=D` with D/results.npz a folder: IsADirectoryError from
    store.discard_result after the simulation before; now one line before any work."""
    run = tmp_path / "run"
    (run / "results.npz").mkdir(parents=True)
    line = exits_2(sim, capsys, *TINY, out=run)
    assert line == (
        f"nats-sim: error: cannot write to the run folder {run}: "
        f"{run / 'results.npz'} is a folder, not a file (remove it)"
    )
    assert sorted(os.listdir(run)) == ["results.npz"]


# ---------------------------------------------------------------- unknown keys


UNKNOWN = [
    # Hydra's 6-line error, exit 1, before.
    ("foo=1", "invalid config: foo=1; allowed: a key of conf/config.yaml; users' own keys go "),
    # Ran as latency 0 and was stored in summary.json before.
    ("+sim.latncy=1", "sim.latncy=1; allowed: a key of conf/config.yaml (did you mean sim.lat"),
    ("trails=3", "invalid config: trails=3; allowed: a key of conf/config.yaml (did you mean "),
    ("latency=0.5", "(did you mean sim.latency?)"),
    ("extra.tag=x", "extra.tag: users' own keys are added with a +: +extra.tag=x"),
]


@pytest.mark.subprocess
@pytest.mark.parametrize("arg,expected", UNKNOWN[:2], ids=[a for a, _ in UNKNOWN[:2]])
def test_unknown_key_one_line_exit_2(tmp_path, arg, expected):
    """`nats-sim foo=1`, `nats-sim +sim.latncy=1` (the real CLI)."""
    r = nats_sim(*TINY, arg, f"hydra.run.dir={tmp_path / 'o'}")
    assert expected in one_line(r)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("arg,expected", UNKNOWN, ids=[a for a, _ in UNKNOWN])
def test_unknown_key_checked_before_hydra(capsys, arg, expected):
    """What `cli()` checks before Hydra starts (in process); known keys, groups, Hydra's
    own settings, flags and +extra. pass."""
    with pytest.raises(SystemExit) as e:
        app._check_keys([*TINY, arg])
    assert e.value.code == 2
    assert expected in one_line(capsys.readouterr().err)
    app._check_keys(
        ["-m", "--cfg", "job", "policy=nats,rnd", "noise=fitted", "experiment=paper_k5",
         "hydra.sweep.dir=x", "hydra/launcher=nats_local", "+extra.tag=x", "~sim.latency",
         "sim.latency=0.5", "k=1,2", "policy.name=mylab.policy"]
    )  # fmt: skip


def test_unknown_keys_in_config_build_and_the_extra_escape(build, sim, tmp_path):
    """Keys that reach config.build (an experiment file, the Python API) are checked too;
    `+extra.NAME=...` holds users' own keys and is stored with the result."""
    with pytest.raises(config.ConfigError, match=r"sim\.latncy=1; .*did you mean sim\.latency"):
        config.build({"sim": {"latncy": 1}})
    with pytest.raises(config.ConfigError, match="policy.temp=2"):
        config.build({"policy": {"name": "nats", "temp": 2}})
    config.build({"extra": {"tag": "baseline", "deep": {"x": 1}}, "policy": "rnd"})
    s = sim(*TINY, "+extra.tag=baseline", out=tmp_path / "r")
    assert s["config"]["extra"] == {"tag": "baseline"}


@pytest.fixture(scope="module")
def build(compose):
    return lambda *overrides: config.build(compose(*overrides))


# ---------------------------------------------------------------- aggregate


def test_aggregate_out_that_is_a_file(result, tmp_path, capsys):
    """`python -m nats_jax.aggregate D --out F` with F a file: FileExistsError before."""
    (tmp_path / "f").write_text("keep")
    with pytest.raises(SystemExit) as e:
        agg.main([str(result), "--out", str(tmp_path / "f")])
    assert e.value.code == 2
    assert one_line(capsys.readouterr().err) == (
        f"aggregate: error: --out {tmp_path / 'f'} is a file, not a folder"
    )
    assert (tmp_path / "f").read_text() == "keep"


def test_aggregate_warns_of_a_job_folder_without_result(result, tmp_path, capsys):
    """A job folder with no summary.json (killed before writing: only .hydra/) was
    passed over without the promised warning; region rows carry no band scales."""
    sweep = tmp_path / "sweep"
    shutil.copytree(result, sweep / "0")
    (sweep / "1" / ".hydra").mkdir(parents=True)
    region = sweep / "2"
    shutil.copytree(result, region)
    summary = json.loads((region / "summary.json").read_text())
    summary["config"]["sensing"]["kind"] = "region"
    store.save_summary(str(region), summary)  # with its new digest
    jobs = agg.load_jobs([str(sweep)], allow_mixed=True)
    err = capsys.readouterr().err
    assert one_line(err) == (
        f"aggregate: warning: skipped {sweep / '1'}: partial result: no summary.json; "
        f"rerun the sweep to recompute it"
    )
    cells = {j["path"]: j["cell"] for j in jobs}
    assert cells[str(sweep / "0")]["band_scale"] == "1-4-9"
    assert cells[str(region)]["band_scale"] is None


# ---------------------------------------------------------------- messages


def test_identical_cell_errors_collapse_into_one_entry():
    """`experiment=noise_robustness T=64`: 196 copies of one report_T message (42,926
    characters) before; one entry naming the count and the span now."""
    run_cfg = {"T": 64, "report_T": [64, 128, 192, 256]}
    with pytest.raises(config.ConfigError) as e:
        config.build(run_cfg)
    msg = str(e.value)
    assert "128, 192, 256 outside; set report_T=null for the default points" in msg
    line = collapse([(i, f"k={i}", msg) for i in range(196)])
    assert line == f"196 cells (#0-#195): {msg}"
    mixed = [(i, f"k={i}", f"reason {i % 6}") for i in range(12)]
    line = collapse(mixed)
    assert line.count("|") == 4 and line.endswith("and 4 more cells for 2 other reasons")
    assert "2 cells (#0, #6): reason 0" in line


def test_no_rate_when_nothing_ran_and_recovered_trials_stated(sim, tmp_path, capsys):
    """Every agent failed at time 0: the summary printed decisions per second before."""
    s = sim(*TINY, "sim.fail_times=[0,0]", out=tmp_path / "r")
    out = capsys.readouterr().out
    assert s["decisions_per_s"] is None
    assert "no measurement completed: every agent failed before its first task ended" in out
    assert "decisions/s" not in out
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    summary["travel_until_recovery"] = {"mean": 0.9, "se": 0.3, "found": 4, "trials": 4}
    app._print_summary(summary, str(tmp_path / "r"))
    assert "over the 4/4 trials fully recovered at some T" in capsys.readouterr().out


# ---------------------------------------------------------------- compilation cache

CACHE_SCRIPT = """
import os, resource, sys
import jax, jax.numpy as jnp
from nats_jax import programs
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
programs.use_compile_cache()
limit = int(sys.argv[1])
if limit:
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
f = jax.jit(lambda x: jnp.sin(jnp.cumsum(x @ x.T)) * 3)
print(float(f(jnp.ones((64, 64))).sum()))
"""


@pytest.mark.subprocess
def test_compilation_cache_never_left_truncated(tmp_path):
    """A run under a file-size limit (a full disk) left entries truncated in place, and
    every later run warned "incomplete or truncated stream" and recompiled, for good.
    Entries are now renamed into place: the limited run leaves only complete ones (or
    none), the next run warns of nothing; an entry truncated by an older version heals."""
    cache = tmp_path / "xla"
    env = dict(ENV, NATS_JAX_COMPILE_CACHE=str(cache))

    def run(limit):
        r = subprocess.run(
            [sys.executable, "-c", CACHE_SCRIPT, str(limit)],
            capture_output=True,
            text=True,
            env=env,
            cwd=REPO,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        return r.stderr

    def entries():
        return {p.name: p.stat().st_size for p in cache.iterdir()}

    err = run(2000)  # the lambda's entry is ~6 kB: its write fails
    assert "cannot write the compilation cache" in err  # one line (xla_cache)
    assert all(size < 2000 for size in entries().values())  # only the small ones, whole
    assert not [n for n in entries() if n.startswith(".tmp-")]
    assert "truncated" not in run(0)
    full = entries()
    assert any(size > 2000 for size in full.values())
    big = max(full, key=full.get)
    (cache / big).write_bytes((cache / big).read_bytes()[:500])  # as jax's own write left it
    assert "truncated" in run(0)  # read once, recompiled, rewritten whole
    assert entries()[big] > 2000  # (its compile time is in it: not the same bytes)
    assert "truncated" not in run(0)
