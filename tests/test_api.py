"""The functional API (`nats_jax.make`) and external policies: the API
reproduces the runner bit for bit; a module outside the package runs like a built-in,
through `nats-sim`, every launcher and aggregation; bad modules are refused."""

import importlib.util
import json
import os
import re
import subprocess
import sys

import jax
import numpy as np
import pytest

import nats_jax
from nats_jax import aggregate as agg
from nats_jax import config
from nats_jax.runner import run_cell, run_cells
from nats_jax.types import Spec

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")
WRAPPER = '''"""NATS through an external module: must reproduce policy=nats bit for bit."""
from nats_jax.policies import nats


def make(spec, sensor):
    return nats.make(spec, sensor)._replace(label="NATS (wrapped)", color="tab:pink")
'''


@pytest.fixture
def wrapper(tmp_path, monkeypatch):
    """Folder holding the module `wrapped_nats`, on sys.path for this test."""
    folder = tmp_path / "mylab"
    folder.mkdir()
    (folder / "wrapped_nats.py").write_text(WRAPPER)
    monkeypatch.syspath_prepend(str(folder))
    return folder


def assert_same(a, b):
    for name, x, y in zip(a._fields, a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)


@pytest.mark.parametrize(
    "mode,kw",
    [("async", {}), ("async", {"latency": 0.3, "p_drop": 0.2}), ("sync", {"p_drop": 0.2})],
)
def test_functional_api_reproduces_runner(mode, kw):
    """jit(vmap(env.rollout)) over a cell's trial keys gives the runner's records."""
    spec = Spec(n1=7, n2=6, J=3, T=20, mode=mode)
    params = nats_jax.make_params(k=2, **kw)
    env = nats_jax.make(spec, params)
    _, rec = jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))(nats_jax.trial_keys(5, 4), params)
    assert_same(rec, run_cell(spec, params, seed=5, trials=4).records)
    # Step by step: init, run in two pieces, finish.
    s = env.init(nats_jax.trial_keys(5, 1)[0], params)
    s, r1 = env.run(s, params, 3)
    s, r2 = env.run(s, params, env.n_steps - 3)
    one = env.finish(jax.tree.map(lambda x, y: np.concatenate([x, y]), r1, r2), params)
    assert_same(one, jax.tree.map(lambda x: x[0], rec))


def test_external_wrapper_reproduces_builtin(wrapper):
    spec = Spec(n1=7, n2=6, J=2, T=16)
    cells = [nats_jax.make_params(k=1), nats_jax.make_params(k=3, latency=0.4)]
    ref = run_cells(spec, cells, [0, 1], trials=4)
    ext = run_cells(Spec(n1=7, n2=6, J=2, T=16, policy="wrapped_nats"), cells, [0, 1], trials=4)
    for a, b in zip(ref, ext):
        assert_same(a.records, b.records)


@pytest.mark.parametrize(
    "source,name,says",
    [
        (None, "no_such_module.policy", "cannot be imported"),
        ("x = 1\n", "nomake", "has no function make"),
        ("def make(spec, sensor):\n    return 3\n", "badmake", "returned int"),
        ("import no_such_dependency\n", "badimport", "No module named 'no_such_dependency'"),
    ],
)
def test_bad_policy_module_refused(tmp_path, monkeypatch, compose, source, name, says):
    if source is not None:
        (tmp_path / f"{name}.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(config.ConfigError) as e:
        config.build(compose(f"policy.name={name}"))
    msg = str(e.value)
    assert e.value.key == "policy" and "\n" not in msg and repr(name) in msg and says in msg


def nats_sim(*args, cwd, pythonpath):
    env = dict(
        ENV,
        PYTHONPATH=os.pathsep.join(
            [str(pythonpath)] + ([ENV["PYTHONPATH"]] if ENV.get("PYTHONPATH") else [])
        ),
    )
    return subprocess.run(
        [sys.executable, "-m", "nats_jax", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=600,
    )


def test_worked_example_runs_outside_the_package(tmp_path):
    """examples/ucb_search.py, run from another folder by `nats-sim policy=ucb_search`."""
    r = nats_sim(
        "policy=ucb_search",
        "grid.n1=8",
        "grid.n2=8",
        "T=32",
        "trials=4",
        "k=2",
        "progress=false",
        "hydra.run.dir=out",
        cwd=tmp_path,
        pythonpath=os.path.join(REPO, "examples"),
    )
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["cell"]["policy"] == "ucb_search"
    full = np.load(tmp_path / "out" / "results.npz")["full_recovery"]
    assert full.shape == (4, 32) and full[:, -1].mean() > 0  # it finds the targets


def test_bad_module_on_the_command_line(tmp_path):
    (tmp_path / "nomake.py").write_text("x = 1\n")
    r = nats_sim("policy=nomake", "hydra.run.dir=out", cwd=tmp_path, pythonpath=tmp_path)
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "'nomake'" in lines[0], r.stderr
    assert not {"results.npz", "summary.json", "recovery.png"} & set(os.listdir(tmp_path / "out"))


SWEEP = [
    "policy=nats,wrapped_nats",
    "k=1,2",
    "sim.fail_times=[5],[5,7]",
    "grid.n1=6",
    "grid.n2=6",
    "J=3",
    "T=24",
    "trials=4",
    "progress=false",
    "hydra.sweep.subdir=${hydra:job.override_dirname}",
]
LAUNCHERS = {
    "batched": [],
    "unbatched": ["hydra.launcher.batch=false"],
    "joblib": ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"],
}


@pytest.mark.parametrize("launcher", list(LAUNCHERS))
def test_external_policy_multirun(tmp_path, wrapper, launcher):
    """An external policy beside a built-in, with failure lists of two lengths (each
    length its own program where cells run alone): every launcher runs it, the wrapper
    equals NATS cell for cell, and aggregation lists it like any policy."""
    joblib = importlib.util.find_spec("hydra_plugins.hydra_joblib_launcher")
    if launcher == "joblib" and joblib is None:
        pytest.skip("hydra-joblib-launcher not installed (extra: nats_jax[joblib])")
    r = nats_sim(
        "-m",
        *SWEEP,
        *LAUNCHERS[launcher],
        f"hydra.sweep.dir={tmp_path / 's'}",
        cwd=tmp_path,
        pythonpath=wrapper,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    folders = {p.name: p for p in (tmp_path / "s").iterdir() if p.is_dir()}
    assert len(folders) == 8, sorted(folders)
    for name, folder in folders.items():
        if "wrapped_nats" in name:
            other = np.load(folders[name.replace("wrapped_nats", "nats")] / "results.npz")
            mine = np.load(folder / "results.npz")
            for key in ("full_recovery", "partial_recovery", "action", "time", "travel"):
                np.testing.assert_array_equal(mine[key], other[key])
    # (The aggregate's cell has no failure column: one failure setting per table.)
    info = agg.aggregate(
        [str(f) for n, f in folders.items() if "fail_times=[5]," in n], str(tmp_path / "agg")
    )
    rows = agg.read_csv(info["table"])
    assert {row["policy"] for row in rows} == {"nats", "wrapped_nats"}
    assert os.path.exists(info["figure"])


def test_readme_python_api_example(tmp_path, monkeypatch):
    """The README's functional-API example runs as written."""
    text = open(os.path.join(REPO, "README.md")).read()
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "nats_jax.make(" in b)
    monkeypatch.chdir(tmp_path)
    exec(compile(block, "README.md", "exec"), {})
    assert (tmp_path / "curve.png").exists()


@pytest.mark.parametrize(
    "spec_kw,params_kw,key",
    [
        ({}, {"k": 300}, "k"),  # k > M = 256
        ({"n1": 8, "n2": 8}, {"k": 100}, "k"),  # k > M = 64
        ({"J": 0}, {}, "J"),  # Spec(J=0)
        ({"T": 2}, {}, "T"),  # T < J
        ({"start_cell": 999}, {}, "grid.start_cell"),
        ({"policy": "bints", "sensing": "region", "one_sided": False}, {"gamma0": 1e4}, "policy"),
        ({"sensing": "no_such_sensor_module"}, {}, "sensing.kind"),
        ({"policy": "no_such_policy_module"}, {}, "policy"),
        ({"estimate": "llr", "sensing": "region", "one_sided": False}, {"gamma0": 1e4}, "estimate"),
        ({"sensing": "region"}, {"gamma0": 1e4}, "noise.model"),
    ],
)
def test_python_api_validates_what_build_validates(spec_kw, params_kw, key):
    """nats_jax.make refuses, with config.build's one-line ConfigError, what the CLI
    refuses (the Python API validates what config.build validates)."""
    with pytest.raises(config.ConfigError) as e:
        nats_jax.make(Spec(**spec_kw), nats_jax.make_params(**params_kw))
    assert e.value.key == key and "\n" not in str(e.value), str(e.value)


@pytest.mark.parametrize(
    "kw,key",
    [
        ({"sigma2": -1.0}, "noise.sigma2"),
        ({"jitter": 1.0}, "sim.jitter"),
        ({"p_drop": 2.0}, "sim.p_drop"),
        ({"band_scale": (1.0, 0.0, 9.0)}, "noise.band_scale"),
        ({"band_scale": (1.0, 4.0, 9.0, 16.0, 25.0)}, "noise.band_scale"),  # 5 bands
        ({"a": 0.0}, "sbl.a"),
    ],
)
def test_make_params_checks_each_number(kw, key):
    with pytest.raises(config.ConfigError) as e:
        nats_jax.make_params(**kw)
    assert e.value.key == key


def test_build_and_the_api_share_one_validation(compose):
    """A Run that config.build accepts passes nats_jax.make's validation unchanged."""
    run = config.build(compose("k=3", "sim.latency=0.5", "sensing=region", "policy=ig"))
    nats_jax.make(run.spec, run.params)  # no error
