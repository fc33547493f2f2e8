"""Users' code checked: broken policies refused in one line naming the module,
every decision checked inside the program at a flag per trial (bit-identical results
when the actions are fine), and params that need another program variant refused.

The broken policies are tests/policies_bad/bad_<what>.py: rnd, with one thing broken."""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from nats_jax import checks, config, simulate
from nats_jax.runner import run_cell

HERE = os.path.dirname(__file__)
BAD_DIR = os.path.join(HERE, "policies_bad")
ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg", PYTHONPATH=BAD_DIR, NATS_JAX_CACHE="")
TINY = ["T=8", "trials=3", "grid.n1=4", "grid.n2=3", "k=1", "J=2", "progress=false"]


@pytest.fixture
def bad_policies(monkeypatch):
    monkeypatch.syspath_prepend(BAD_DIR)


def refused(sim, capsys, tmp_path, *args):
    """(stderr line, files left) of an in-process `nats-sim ARGS` that must exit 2."""
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        sim(*TINY, *args, out=out)
    assert e.value.code == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in lines[0], lines
    files = set(os.listdir(out)) if out.exists() else set()
    assert not files & {"results.npz", "summary.json", "recovery.png"}
    return lines[0]


@pytest.mark.parametrize(
    "what,expected",
    [
        # A + 5 (48 actions on 4 x 3) and -1 used to run, clamped by the gather.
        ("past", "returned action 53 at trial 0, agent 0, after 1 measurement: outside"),
        ("minus", "returned action -1 at trial 0, agent 0, after 1 measurement: outside"),
        ("invalid", "returned action 2 at trial 0, agent 0, after 1 measurement: an action "),
        ("nan", "at trial 0, agent 0, after 0 measurements: decided from a belief that is not"),
        # A float action: a 56-line traceback; make() raising: 29 lines (exit 1).
        ("float", "policy module 'bad_float': decide returned float32 (), not an integer"),
        ("make_raises", "make(spec, sensor) raised RuntimeError: no such sensor"),
        ("decide_raises", "decide(key, view, params, belief) raised ValueError: decide is not"),
        # A float support compared with the truth elementwise, silently, before.
        ("estimate_float", "estimate(prec, hy, params, belief) returned float32 (12,), not a "),
    ],
)
def test_broken_policy_refused_in_one_line(bad_policies, sim, capsys, tmp_path, what, expected):
    line = refused(sim, capsys, tmp_path, f"policy=bad_{what}")
    assert line.startswith("nats-sim: error: ") and expected in line, line
    if what in ("past", "minus", "invalid", "nan"):
        assert f"policy 'bad_{what}'" in line and "3 of 3 trials" in line
        assert "sim.check_actions=false" in line


def test_check_actions_false_runs_the_broken_policy(bad_policies, sim, tmp_path):
    summary = sim(*TINY, "policy=bad_invalid", "sim.check_actions=false", out=tmp_path / "r")
    assert summary["cell"]["policy"] == "bad_invalid"


@pytest.mark.subprocess
def test_cli_batched_sweep_of_a_broken_policy_exit_2_one_line_no_files(tmp_path):
    """`nats-sim -m k=1,2 policy=bad_past ...` (the real CLI, the batching launcher):
    exit 2, one line on stderr, no result files in any cell."""
    args = [a for a in TINY if not a.startswith("k=")]
    r = subprocess.run(
        [sys.executable, "-m", "nats_jax", "-m", "k=1,2", *args, "policy=bad_past",
         f"hydra.sweep.dir={tmp_path}"],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=os.path.join(HERE, ".."),
        timeout=600,
    )  # fmt: skip
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("nats-sim: error: cells #0, #1: run refused, not written: ")
    assert "policy 'bad_past' returned action 53 at trial 0, agent 0" in lines[0]
    assert not [p for p in tmp_path.rglob("*") if p.name in ("results.npz", "summary.json")]


def test_checked_results_are_bit_identical_and_flag_nothing():
    """The check adds a flag per trial and changes no result array (sync mode with drops
    and an async cell with latency: both decision sites, all three data sources)."""
    for overrides in (
        {"sim": {"mode": "sync", "p_drop": 0.3}},
        {"sim": {"latency": 0.5}, "policy": "ig"},
    ):
        cfg = {"T": 24, "trials": 4, "grid": {"n1": 6, "n2": 5}, "k": 2, "J": 3, **overrides}
        on = config.build(cfg)
        off = config.build({**cfg, "sim": {**cfg["sim"], "check_actions": False}})
        assert on.spec.check_actions and not off.spec.check_actions
        a = run_cell(on.spec, on.params, 0, 4).records
        b = run_cell(off.spec, off.params, 0, 4).records
        for f in a._fields:
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_refuse_names_the_first_bad_trial():
    spec = config.build({"grid": {"n1": 4, "n2": 3}, "T": 8, "J": 2}).spec
    check = np.zeros((5, 4), np.int32)
    checks.refuse(spec, check)  # nothing bad: no error
    check[3] = [checks.RANGE, 6, 1, 999]
    check[4] = [checks.INVALID, 2, 0, 7]
    with pytest.raises(checks.ActionError) as e:
        checks.refuse(spec, check, trial0=10, actions=48)
    assert str(e.value).startswith("policy 'nats' returned action 999 at trial 13, agent 1, ")
    assert "after 6 measurements: outside the action table [0, 47]; 2 of 5 trials" in str(e.value)


def test_params_that_need_another_variant_are_refused():
    """make(spec, params) fixes the program variant from params: run with latency or
    drops it used to give the latency-0 actions silently."""
    run = config.build({"grid": {"n1": 4, "n2": 3}, "T": 8, "J": 2})
    env = simulate.make(run.spec, run.params)  # latency 0, no drops: "pooled"
    key = jax.random.PRNGKey(0)
    assert (np.asarray(env.init(key, run.params).check) == 0).all()
    for change in ({"latency": 0.5}, {"p_drop": 1.0}):
        other = run.params._replace(**{k: np.float32(v) for k, v in change.items()})
        with pytest.raises(checks.ActionError, match="another program variant than 'pooled'"):
            env.init(key, other)  # concrete params: at once
        flag = np.asarray(jax.jit(env.init)(key, other).check)  # traced: flagged
        assert flag[0] == checks.VARIANT
        with pytest.raises(checks.ActionError, match="trial 0 ran with params that need"):
            checks.refuse(run.spec, flag[None])
    # make(spec) serves any params ("history"): nothing flagged.
    any_env = simulate.make(run.spec)
    other = run.params._replace(latency=np.float32(0.5))
    assert (np.asarray(any_env.init(key, other).check) == 0).all()
