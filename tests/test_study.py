"""Study speed: programs compiled side by side are the programs compiled one by one
(same compiled text, same arrays), and `nats-bench --study` splits a sweep's wall time."""

import dataclasses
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


def test_traced_noise_model_and_estimate_give_the_separate_programs_arrays():
    """One program for cells of both noise models and both estimates (batch.plan's, the
    spec leaving them to the cells' traced Params.one_sided / Params.llr; the two
    estimates recorded by one simulation) gives the cells of the two static programs that
    differ in both (one-sided with the policy's estimate, Gaussian with llr) their arrays,
    bit for bit (rnd: cheap to compile; the readings, the clip evidence of the
    llr estimate and both estimates are the simulator's, not the policy's)."""
    from nats_jax import batch

    cfgs = [
        {**TINY, "policy": {"name": "rnd"}, "noise": {"model": m, "sigma2": 0.05}, "estimate": e}
        for m in ("one_sided", "gaussian")
        for e in ("policy", "llr")
    ]
    (group,) = batch.plan(cfgs)
    assert group.spec.one_sided is None and group.spec.estimate is None
    runs = [config.build(c) for c in cfgs]
    sims, _ = runner._simulations(group.spec, [r.params for r in runs], [3] * 4)
    assert len(sims) == 2  # both estimates of a noise model: one simulation
    traced = runner.run_cells(group.spec, [r.params for r in runs], [3] * 4, 4)
    differ = 0
    for i, (run, got) in enumerate(zip(runs, traced)):
        assert run.spec == dataclasses.replace(group.spec, one_sided=run.spec.one_sided,
                                               estimate=run.spec.estimate)  # fmt: skip
        differ += not np.array_equal(got.records.partial, traced[0].records.partial)
        if i in (1, 2):  # the two static programs that differ in both switches suffice
            continue
        alone = runner.run_cell(run.spec, run.params, 3, 4)
        for x, y in zip(got.records, alone.records):
            np.testing.assert_array_equal(x, y)
    assert differ >= 2  # the four cells are not one cell's arrays four times
    uniform = batch.plan(cfgs[:2])  # one noise model: its static program
    assert uniform[0].spec.one_sided is True and uniform[0].spec.estimate is None


def test_a_policy_with_a_static_noise_model_keeps_a_program_per_model():
    """nats_exact (and rsi) declare static_noise_model: with the model traced their arrays
    were not bit for bit the static program's (nats_exact's error table rounds its
    normal tails differently in a select of two fused sides), so their cells keep one
    program per noise model; the estimate is still traced."""
    from nats_jax import batch

    cfgs = [
        {**TINY, "policy": {"name": p}, "noise": {"model": m}, "estimate": e}
        for p in ("nats_exact", "nats")
        for m in ("one_sided", "gaussian")
        for e in ("policy", "llr")
    ]
    groups = batch.plan(cfgs)
    got = sorted((g.spec.policy, g.spec.one_sided, g.spec.estimate, len(g.members)) for g in groups)
    assert got == [("nats", None, None, 4), ("nats_exact", False, None, 2),
                   ("nats_exact", True, None, 2)]  # fmt: skip


def test_travel_settings_batched_give_the_shared_programs_arrays(monkeypatch):
    """Cells that all have a travel term run their alpha and radius batched, as one
    program run (an Optuna batch of proposals): the arrays of the programs that share
    them (one run per setting, programs.SHARED), bit for bit."""
    base = {**TINY, "T": 16, "sim": {"speed": 1.0}}
    cfgs = [{**base, "reward": {"alpha": a, "radius": r}} for a, r in
            [(0.1, None), (0.3, 2.5), (1.0, None), (0.3, None)]]  # fmt: skip
    runs = [config.build(c) for c in cfgs]
    spec = runs[0].spec
    assert all(r.spec == spec for r in runs)
    params = [r.params for r in runs]
    plans = runner._plans(spec, params, 4, None)
    assert len(plans) == 1 and plans[0][-1] is True  # one batched run
    batched = runner.run_cells(spec, params, [5] * 4, 4)
    monkeypatch.setattr(programs, "has_travel", lambda p: False)
    assert len(runner._plans(spec, params, 4, None)) == 4  # one run per setting
    shared = runner.run_cells(spec, params, [5] * 4, 4)
    for a, b in zip(batched, shared):
        for x, y in zip(a.records, b.records):
            np.testing.assert_array_equal(x, y)
    assert not np.array_equal(batched[0].records.action, batched[2].records.action)


def test_unrolled_threefry_keeps_every_draw():
    """programs.unrolled_threefry (threefry2x32 lowered unrolled on CPU: fewer kernels to
    compile) gives the bits of JAX's rolled CPU lowering for the kinds of draws a trial
    makes (keys folded in and split, uniforms, normals, a choice, raw bits), batched as
    a program batches them; the rolled loop (a while loop per draw) is gone."""
    import jax.numpy as jnp
    from jax._src.random import threefry2x32 as tf
    from jax.interpreters import mlir

    def draws(key):
        k1, k2 = jax.random.split(jax.random.fold_in(key, 3))
        return (
            jax.random.uniform(k1, (7,)),
            jax.random.normal(k2, (5, 3)),
            jax.random.choice(jax.random.fold_in(k2, 1), 10, (4,)),
            jax.random.bits(k1, (3,)),
        )

    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(7), i))(jnp.arange(6))

    def lowered():  # a new function each time: lowered with the rule registered now
        return jax.jit(jax.vmap(lambda k: draws(k))).lower(keys)

    programs.unrolled_threefry()
    unrolled = lowered()
    mlir.register_lowering(tf.threefry2x32_p, tf._threefry2x32_cpu_lowering_rule, platform="cpu")
    try:
        rolled = lowered()
    finally:  # the process's programs keep the unrolled lowering
        mlir.register_lowering(
            tf.threefry2x32_p, tf._threefry2x32_lowering_rule, platform="cpu", inline=False
        )
    assert "stablehlo.while" in rolled.as_text()
    assert "stablehlo.while" not in unrolled.as_text()
    for a, b in zip(unrolled.compile()(keys), rolled.compile()(keys)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_sweep_over_policies_is_one_program_with_each_policy_s_arrays():
    """Cells that differ only in a policy whose belief is the sensor's posterior and its
    table (`policies.joinable`) are one group (batch.plan): one compiled program for all,
    the cell's policy an unbatched index (Params.policy, `policies.switch`), each cell's
    arrays those of its own policy's program, bit for bit; a policy with its own belief
    (nats_exact's clip evidence) keeps its own program and is refused by the switch."""
    from nats_jax import batch, policies

    names = ("rnd", "ig", "nats", "nats_exact", "point")
    cfgs = [{**TINY, "policy": {"name": p}} for p in names]
    groups = batch.plan(cfgs)
    got = sorted((str(g.spec.policy), tuple(g.members)) for g in groups)
    assert got == [("('ig', 'nats', 'rnd')", (0, 1, 2)), ("nats_exact", (3,)), ("point", (4,))]
    group = batch.plan(cfgs[:2])[0]  # rnd and ig run (cheap to compile)
    assert group.spec.policy == ("ig", "rnd")
    runs = [config.build(c) for c in cfgs[:2]]
    before = set(programs._PROGRAMS)
    together = runner.run_cells(group.spec, [batch.params(group, r) for r in runs], [4] * 2, 4)
    assert len(set(programs._PROGRAMS) - before) == 1  # one program for both
    assert [float(r.compile_s) > 0 for r in together].count(True) == 1
    for run, got in zip(runs, together):
        alone = runner.run_cell(run.spec, run.params, 4, 4)
        for x, y in zip(got.records, alone.records):
            np.testing.assert_array_equal(x, y)
    assert not np.array_equal(together[0].records.action, together[1].records.action)
    spec = dataclasses.replace(group.spec, policy=("rnd", "nats_exact"))
    with pytest.raises(policies.PolicyError, match="'nats_exact' cannot share a program"):
        policies.declared(spec)
