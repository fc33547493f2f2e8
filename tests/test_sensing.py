"""Sensing as a component: the sensor interface, users' own sensors
(a module on the path, through `nats-sim`, a batched multirun and the re-export
wrappers), refusals of bad sensor modules, the disc example, render under region
sensing, and the import graph (no cycles, also none in function-level imports)."""

import ast
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from nats_jax import config
from nats_jax.runner import run_cell

REPO = pathlib.Path(__file__).resolve().parents[1]
ENV = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")
EXAMPLES = REPO / "examples"
REEXPORT = {
    "wrapped_pyramid": "from nats_jax.sensing.pyramid import make  # noqa: F401\n",
    "wrapped_region": "from nats_jax.sensing.region import make, validate  # noqa: F401\n",
}
SMALL = {"grid": {"n1": 6, "n2": 6}, "T": 24, "J": 3, "k": 2, "trials": 6}
REGION = {"noise": {"model": "gaussian", "sigma2": 0.01}, "sbl": {"gamma0": 1e4}}


@pytest.fixture
def wrappers(tmp_path, monkeypatch):
    """A folder (on sys.path for this test) holding modules that re-export the
    built-in sensors' make."""
    for name, text in REEXPORT.items():
        (tmp_path / f"{name}.py").write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def _records(cfg, seed=1):
    run = config.build(cfg)
    return run_cell(run.spec, run.params, seed, run.trials).records


def _same(a, b):
    for name, x, y in zip(a._fields, a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)


@pytest.mark.parametrize(
    "builtin,wrapper,extra,policy",
    [
        ("pyramid", "wrapped_pyramid", {}, "nats"),
        ("pyramid", "wrapped_pyramid", {"sim": {"latency": 0.5, "p_drop": 0.2}}, "bints"),
        ("region", "wrapped_region", REGION, "nats"),
        ("region", "wrapped_region", {**REGION, "sim": {"mode": "sync"}}, "ig"),
    ],
)
def test_reexported_sensor_is_bit_identical(wrappers, builtin, wrapper, extra, policy):
    """A module that re-exports a built-in sensor's make runs the built-in, bit for bit."""
    cfg = {**SMALL, **extra, "policy": {"name": policy}}
    ref = _records({**cfg, "sensing": {"kind": builtin}})
    ext = _records({**cfg, "sensing": {"kind": wrapper}})
    _same(ref, ext)
    assert np.asarray(ref.partial).std() > 0  # not a run that does nothing


def test_per_agent_candidates_of_a_users_sensor(monkeypatch):
    """tests/sensors_user/parity_sensor.py: agent j may take only actions of parity j
    (`Sensor.agent_candidates`). Through the config check and the loop, nats and rnd
    agents keep to their parity; nats's error of an agent's candidates
    (`sensing.candidate_error`, their own variances) equals the belief model's
    (`BeliefModel.expected_error`, the table's band variances: the same sigma2) on
    them, and rnd's agents draw uniformly among theirs (chi-square)."""
    import jax
    import jax.numpy as jnp

    from nats_jax import sensing
    from nats_jax.sensing import CellStats
    from nats_jax.types import Spec
    from nats_jax.world import make_grid

    monkeypatch.syspath_prepend(str(REPO / "tests" / "sensors_user"))
    base = {"grid": {"n1": 4, "n2": 4}, "T": 40, "J": 2, "k": 2, "trials": 4}
    for policy in ("nats", "rnd"):
        rec = _records({**base, "policy": {"name": policy}, "sensing": {"kind": "parity_sensor"}})
        agent, action = np.asarray(rec.agent), np.asarray(rec.action)
        assert set(np.unique(agent)) == {0, 1}, policy
        assert (action % 2 == agent % 2).all(), policy
        if policy == "rnd":  # 8 actions per agent, 160 draws: uniform (chi2, 7 dof, p = 0.001)
            counts = np.bincount(action[agent == 0] // 2, minlength=8)
            want = counts.sum() / 8
            assert ((counts - want) ** 2 / want).sum() < 24.3, counts
    spec = Spec(n1=4, n2=4, J=2, sensing="parity_sensor")
    sensor = sensing.load(spec, make_grid(4, 4))
    params = config.make_params(k=2)
    key = jax.random.PRNGKey(3)
    stats = CellStats(jax.random.uniform(key, (16,)) * 400, jax.random.normal(key, (16,)) * 9)
    post = sensor.model.posterior(*stats, params)
    bt = (jax.random.uniform(jax.random.PRNGKey(4), (16,)) < 0.2) * params.mu_s
    var = sensor.belief_var(params)
    whole = np.asarray(sensor.model.expected_error(bt, post, stats, var))
    for j in (0, 1):
        L = np.asarray(sensor.expected_error(bt, post, stats, var, jnp.int32(j), 0, params))
        ok = np.asarray(sensor.valid_actions(jnp.int32(j), 0, params))
        assert (ok == (np.arange(16) % 2 == j)).all()
        np.testing.assert_allclose(L[ok], whole[ok], rtol=1e-5)


def _manhattan(grid, p, q):
    """Metres |dx| + |dy| between cells p and q (arrays), from the grid's cell indices."""
    n1, cs = grid.n1, grid.cell_size
    return (np.abs(p % n1 - q % n1) + np.abs(p // n1 - q // n1)) * cs


def test_a_users_distances_give_the_loops_and_casts_travel(monkeypatch):
    """tests/sensors_user/manhattan_sensor.py: the pyramid's views, travel in metres
    |dx| + |dy|. The loop's metres (records' travel, per agent) and completion times
    (jitter 0: a task lasts sense_time + metres / speed, back to back) equal those
    computed here from the grid and the actions taken; CAST's imagined step costs
    sense_time + metres / speed (a child's time, and the reward's cost term); NATS's
    travel term reads the same metres. Straight-line metres would differ on these moves."""
    import jax
    import jax.numpy as jnp

    from nats_jax import sensing, simulate
    from nats_jax.policies import cast, nats
    from nats_jax.sensing import CellStats
    from nats_jax.types import Spec
    from nats_jax.world import make_grid

    monkeypatch.syspath_prepend(str(REPO / "tests" / "sensors_user"))
    cs, speed, st = 0.7, 1.3, 0.5
    spec = Spec(n1=5, n2=4, J=2, T=14, cell_size=cs, sensing="manhattan_sensor", policy="rnd")
    params = config.make_params(k=1, speed=speed, jitter=0.0, sense_time=st)
    env = simulate.make(spec, params)
    grid, pos_of = env.sensor.grid, np.asarray(env.sensor.table.pos)
    keys = simulate.trial_keys(2, 3)
    _, rec = jax.jit(jax.vmap(env.rollout, in_axes=(0, None)))(keys, params)
    agent, action = np.asarray(rec.agent), np.asarray(rec.action)
    time, travel = np.asarray(rec.time, np.float64), np.asarray(rec.travel, np.float64)
    straight = []
    for i in range(keys.shape[0]):
        here = np.full(spec.J, spec.start_cell)
        clock, metres = np.zeros(spec.J), np.zeros(spec.J)
        for t in range(spec.T):
            j, there = agent[i, t], pos_of[action[i, t]]
            leg = _manhattan(grid, here[j], there)
            straight.append(np.hypot(*(grid.xy[there] - grid.xy[here[j]])) != leg)
            clock[j] += st + leg / speed
            metres[j] += leg
            here[j] = there
            np.testing.assert_allclose(time[i, t], clock[j], rtol=1e-5, err_msg=f"{i}, {t}")
            np.testing.assert_allclose(travel[i, t], metres, rtol=1e-5, err_msg=f"{i}, {t}")
    assert np.mean(straight) > 0.3  # most moves are not along one row or column

    # CAST's imagined step from every cell p to every action a (no readings yet).
    spec = Spec(n1=5, n2=4, J=2, sensing="manhattan_sensor", cell_size=cs, policy="cast")
    sensor = sensing.load(spec, make_grid(5, 4, cs))
    m = cast.model(spec, sensor)
    M, A = sensor.grid.M, pos_of.size
    stats = CellStats(jnp.zeros(M), jnp.zeros(M))
    post = sensor.model.posterior(*stats, params)
    bt = jnp.zeros(M).at[3].set(params.mu_s)
    P, a = (jnp.asarray(x.ravel()) for x in np.meshgrid(np.arange(M), np.arange(A)))

    def step(p, a, cost):
        node = cast.Node(stats, p, jnp.zeros(()), jnp.int32(0), jnp.zeros(()), jnp.zeros(m.K, int))
        priced = params._replace(cost=jnp.asarray(cost, params.cost.dtype))
        r, child, _ = m.step(jax.random.PRNGKey(0), bt, post, jnp.int32(1), node, a, priced)
        return r, child.time

    run = jax.jit(jax.vmap(step, in_axes=(0, 0, None)))
    (r0, dur), (r1, _) = run(P, a, 0.0), run(P, a, 0.25)
    want = st + _manhattan(sensor.grid, np.asarray(P), pos_of[np.asarray(a)]) / speed
    np.testing.assert_allclose(np.asarray(dur), want, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(r0 - r1), 0.25 * want, rtol=1e-5, atol=1e-6)
    p = nats.parts(spec, sensor)
    for cell in (0, 7, M - 1):
        got = np.asarray(p.dist_from(jnp.int32(0), jnp.int32(cell), params))
        np.testing.assert_allclose(got, _manhattan(sensor.grid, cell, pos_of), rtol=1e-6)


@pytest.mark.parametrize("policy", ["nats", "rnd", "ig", "bints", "point"])
def test_disc_sensor_runs_every_policy(monkeypatch, policy):
    """examples/disc_sensor.py with built-in policies, on the path like a user's module;
    NATS finds the targets of an easy cell more often than chance."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    cfg = {**SMALL, "T": 36, "trials": 8, "policy": {"name": policy}}
    rec = _records({**cfg, "sensing": {"kind": "disc_sensor", "radius": 2}})
    assert np.asarray(rec.full).shape == (8, 36)
    if policy == "nats":
        assert np.asarray(rec.full)[:, -1].mean() >= 0.5


def test_disc_sensor_model(monkeypatch):
    """The disc's table and variances are those its docstring states."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    import disc_sensor

    from nats_jax.types import Spec
    from nats_jax.world import make_grid

    spec = Spec(n1=7, n2=5, sensing="disc_sensor", sensor_options=(("radius", 2),))
    grid = make_grid(7, 5)
    sensor = disc_sensor.make(spec, grid)
    tab = sensor.table
    assert tab.cells.shape == (35, 13)  # 13 cells within distance 2
    a = 2 * 7 + 3  # the centre cell (l=3, h=2): the whole disc inside
    got = sorted(zip(tab.cells[a][tab.valid[a]].tolist(), tab.band[a][tab.valid[a]].tolist()))
    want = sorted(
        ((2 + dh) * 7 + 3 + dl, int(np.rint(np.hypot(dl, dh))))
        for dl in range(-2, 3)
        for dh in range(-2, 3)
        if dl * dl + dh * dh <= 4
    )
    assert got == want
    assert tab.valid[0].sum() == 6  # a corner: the quarter disc (0,0),(1,0),(2,0),(0,1),(1,1),(0,2)
    params = config.make_params(sigma2=0.01)
    np.testing.assert_allclose(np.asarray(sensor.belief_var(params)), [0.01, 0.02, 0.05])


@pytest.mark.parametrize(
    "source,name,says",
    [
        (None, "no_such_module.sensor", "cannot be imported"),
        ("x = 1\n", "nomake_sensor", "has no function make"),
        ("def make(spec, grid, visibility=None):\n    return 3\n", "bad_sensor", "returned int"),
        ("import no_such_dependency\n", "badimport_sensor", "No module named"),
        ("def make(spec, grid, visibility=None):\n    1 / 0\n", "crash_sensor", "ZeroDivision"),
    ],
)
def test_bad_sensor_module_refused(tmp_path, monkeypatch, source, name, says):
    if source is not None:
        (tmp_path / f"{name}.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(config.ConfigError) as e:
        config.build({**SMALL, "sensing": {"kind": name}})
    msg = str(e.value)
    assert e.value.key == "sensing.kind" and "\n" not in msg and repr(name) in msg and says in msg


@pytest.mark.parametrize(
    "cfg,key",
    [
        ({"policy": {"name": "bints"}, "sensing": {"kind": "region"}, **REGION}, "policy"),
        ({"policy": {"name": "rsi"}, "sensing": {"kind": "region"}, **REGION}, "policy"),
        ({"estimate": "llr", "sensing": {"kind": "region"}, **REGION}, "estimate"),
        ({"sensing": {"kind": "disc_sensor", "radius": 0}}, "sensing.radius"),
        ({"sensing": {"kind": "disc_sensor", "width": 3}}, "sensing.width"),
    ],
)
def test_mismatches_are_refused_in_one_line(monkeypatch, cfg, key):
    """Per-cell policies (and the llr estimate) with dense-row statistics, and a
    sensor's own bad keys, are refused with one line naming the key."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    with pytest.raises(config.ConfigError) as e:
        config.build({**SMALL, **cfg})
    assert e.value.key == key and "\n" not in str(e.value), str(e.value)


def nats_sim(*args, cwd, pythonpath):
    env = dict(ENV, PYTHONPATH=os.pathsep.join([str(p) for p in pythonpath]))
    return subprocess.run(
        [sys.executable, "-m", "nats_jax", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=600,
    )


CELL = ["grid.n1=6", "grid.n2=6", "T=24", "J=3", "trials=4", "progress=false"]


@pytest.mark.subprocess
@pytest.mark.parametrize("policy", ["nats", "rnd"])
def test_disc_sensor_through_nats_sim(tmp_path, policy):
    """`PYTHONPATH=examples nats-sim sensing=disc_sensor policy=...` from another folder."""
    r = nats_sim(
        "sensing=disc_sensor", f"policy={policy}", *CELL, "hydra.run.dir=out",
        cwd=tmp_path, pythonpath=[EXAMPLES],
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    full = np.load(tmp_path / "out" / "results.npz")["full_recovery"]
    assert full.shape == (4, 24)


@pytest.mark.subprocess
def test_external_sensor_multirun_batched(tmp_path, wrappers):
    """A user's sensor module from a temporary folder in a batched multirun beside the
    built-in it re-exports: every cell runs, and the wrapper's equal the built-in's."""
    r = nats_sim(
        "-m", "sensing=pyramid,wrapped_pyramid", "k=1,2", *CELL,
        "hydra.sweep.subdir=${hydra:job.override_dirname}",
        f"hydra.sweep.dir={tmp_path / 's'}",
        cwd=tmp_path, pythonpath=[wrappers],
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    folders = {p.name: p for p in (tmp_path / "s").iterdir() if p.is_dir()}
    assert len(folders) == 4, sorted(folders)
    for name, folder in folders.items():
        if "wrapped_pyramid" in name:
            mine = np.load(folder / "results.npz")
            other = np.load(folders[name.replace("wrapped_pyramid", "pyramid")] / "results.npz")
            for key in ("full_recovery", "partial_recovery", "action", "time"):
                np.testing.assert_array_equal(mine[key], other[key])


@pytest.mark.subprocess
def test_bad_sensor_on_the_command_line(tmp_path):
    (tmp_path / "nomake.py").write_text("x = 1\n")
    r = nats_sim("sensing=nomake", "hydra.run.dir=out", cwd=tmp_path, pythonpath=[tmp_path])
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "'nomake'" in lines[0], r.stderr
    assert (
        not (tmp_path / "out").exists()
        or not os.listdir(tmp_path / "out")
        or not {
            "results.npz",
            "summary.json",
        }
        & set(os.listdir(tmp_path / "out"))
    )


def test_render_under_region_sensing(sim, tmp_path):
    """render=true with sensing=region writes the episode picture; the trace's sensed
    squares are the actions' squares and its posterior mean is finite."""
    from nats_jax.trace import trace_trial

    out = tmp_path / "run"
    sim(
        "sensing=region", "grid.n1=6", "grid.n2=6", "T=12", "J=2", "trials=2", "k=1",
        "render=true", "progress=false", out=out,
    )  # fmt: skip
    assert (out / "episode.png").exists()
    run = config.build({**SMALL, **REGION, "T": 12, "sensing": {"kind": "region"}})
    tr = trace_trial(run.spec, run.params, 0)
    from nats_jax.sensing import region
    from nats_jax.world import make_grid

    tab = region.table(make_grid(6, 6))
    for t, a in enumerate(tr.records.action):
        want = set(tab.cells[a][tab.valid[a]].tolist())
        assert set(tr.cells[t][tr.cells[t] < 36].tolist()) == want
    assert np.isfinite(tr.mu).all() and tr.mu.shape == (12, 36)


def _imports(path: pathlib.Path, package: str) -> set[str]:
    """Every nats_jax module `path` imports, at top level or inside functions."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("nats_jax")}
        elif isinstance(node, ast.ImportFrom) and node.module:
            mod = node.module
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + [mod])
            if mod.startswith("nats_jax"):
                out.add(mod)
                out |= {f"{mod}.{a.name}" for a in node.names}
    return out


def import_cycles(root: pathlib.Path) -> list:
    """Cycles of the import graph of the package at `root` (function-level imports
    included; importing a.b.c also imports the packages a.b and a, except the root's
    lazy __init__)."""
    mods = {}
    for p in root.rglob("*.py"):
        parts = p.relative_to(root.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = p
    graph = {}
    for name, p in mods.items():
        pkg = name if p.name == "__init__.py" else name.rsplit(".", 1)[0]
        deps = set()
        for d in _imports(p, pkg):
            while d.count("."):  # the module and the packages above it
                if d in mods:
                    deps.add(d)
                d = d.rsplit(".", 1)[0]
        graph[name] = deps - {name}
    cycles, state = [], {}

    def visit(n, stack):
        state[n] = 1
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d) :] + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    return cycles


def test_no_import_cycles():
    """The package's import graph (function-level imports included) has no cycle."""
    assert import_cycles(REPO / "nats_jax") == []
