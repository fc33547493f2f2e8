"""Study speed: programs compiled side by side are the programs compiled one by one
(same compiled text, same arrays), and `nats-bench --study` splits a sweep's wall time."""

import json
import os
import re
import subprocess
import sys
import threading

import jax
import numpy as np
import pytest

from nats_jax import config, programs, runner

ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg", NATS_JAX_COMPILE_CACHE="off")
TINY = {"T": 12, "grid": {"n1": 6, "n2": 5}, "k": 2, "J": 2}


def _cells():
    out = []
    for policy in ("rnd", "point"):  # cheap to compile
        run = config.build({**TINY, "policy": {"name": policy}})
        out.append((run.spec, [run.params, run.params._replace(sigma2=run.params.sigma2 * 2)]))
    return out


def _text(compiled) -> str:
    """A compiled program's text without its source locations (the tables of files and
    stack frames, `metadata={...}`): a tracing thread's stack differs from the main one's."""
    text = re.sub(r", metadata=\{[^}]*\}", "", compiled.as_text())
    tables = ("FileNames", "FunctionNames", "FileLocations", "StackFrames")
    return "\n".join(
        line
        for line in text.splitlines()
        if not re.match(r'^\s*\d+ ["{]', line) and not line.startswith(tables)
    )


def _compiled(cells):
    return [
        _text(p.run) + _text(p.init)
        for spec, params in cells
        for key, p in programs._PROGRAMS.items()
        if key[0] == spec
    ]


@pytest.fixture
def no_disk_cache():
    """Programs compiled here, not loaded from the persistent cache (a loaded program's
    text is not the compiled one's)."""
    old = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    yield
    jax.config.update("jax_enable_compilation_cache", old)


def test_concurrent_compiles_give_the_same_programs(no_disk_cache):
    cells = _cells()
    programs._PROGRAMS.clear()
    threads = [threading.Thread(target=runner.compile_cells, args=(s, p, 4)) for s, p in cells]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    side_by_side = _compiled(cells)
    res_threads = [runner.run_cells(s, p, [0, 1], 4) for s, p in cells]  # compiled: no new
    programs._PROGRAMS.clear()
    for s, p in cells:
        runner.compile_cells(s, p, 4)
    assert len(side_by_side) == 2 and side_by_side == _compiled(cells)
    for (s, p), got in zip(cells, res_threads):
        for a, b in zip(got, runner.run_cells(s, p, [0, 1], 4)):
            for x, y in zip(a.records, b.records):
                np.testing.assert_array_equal(x, y)


def test_study_splits_a_sweep_by_stage(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "nats_jax.bench", "--study", "--json", "policy=rnd",
         "noise.sigma2=0.005,0.01", "T=10", "trials=3", "grid.n1=6", "grid.n2=5",
         f"hydra.sweep.dir={tmp_path}"],
        capture_output=True, text=True, env=ENV, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    st = json.loads(r.stdout.strip().splitlines()[-1])
    stages = ("start-up", "composition", "check", "compile", "simulation", "writing", "other")
    assert st["cells"] == 2 and all(st[s] >= 0 for s in stages[:-1])
    assert abs(sum(st[s] for s in stages) - st["wall"]) < 1e-6
    assert st["compile"] > 0 and st["simulation"] > 0 and st["writing"] > 0
    assert len(list(tmp_path.glob("*/results.npz"))) == 2
