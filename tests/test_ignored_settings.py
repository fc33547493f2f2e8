"""Nothing ignored or found out late: settings a team would ignore or override are
refused, what the outputs need is checked before any work, the Python API refuses
what the CLI refuses (one ConfigError naming the field), and the smaller cases. Each
case names the command it stands for; all run in this process (`config.build`, the
`sim` fixture: what `nats-sim` runs after Hydra composed the config)."""

import os

import pytest

from nats_jax import config

TINY = ["T=8", "trials=2", "grid.n1=5", "grid.n2=5", "k=1", "progress=false"]
RESULT_FILES = {"results.npz", "summary.json", "recovery.png", "episode.gif", "episode.png"}


@pytest.fixture(scope="module")
def build(compose):
    return lambda *overrides: config.build(compose(*TINY, *overrides))


def refused(build, *overrides):
    with pytest.raises(config.ConfigError) as e:
        build(*overrides)
    assert "\n" not in str(e.value)
    return e.value


# ---------------------------------------------------------------- teams


TEAM_CASES = [
    # ran the team's sensors while summary.json said region
    (["sensing=region"], "sensing", "the team's ground and aerial sensors replace it"),
    # ran J = 3 while the stored config (and the aggregate's J column) said 5
    (["J=5"], "J", "3 with team.kind=ground_aerial (J follows team.agents; set J=3)"),
    # ran on the team's static table although docs/results/teams.md says refused
    (["policy=bints"], "policy", "bints is not built for a team's per-agent readings"),
    (["policy=nats_exact"], "policy", "nats_exact is not built"),
    (["policy=ig"], "policy", "ig is not built"),
    (["policy=nats_flat"], "policy", "nats_flat is not built"),
    # the team's variance scales replace these: ran as if unset
    (["noise.band_scale=[1,2,3]"], "noise.band_scale", "their own variance scales"),
    (["noise=fitted"], "noise.samples", "their own variance scales"),
    (["+sensing.radius=2"], "sensing.radius", "no sensing key with a team"),
]


def test_team_refuses_what_it_ignores_or_overrides(build):
    for overrides, key, says in TEAM_CASES:
        e = refused(build, "team=ground_aerial", *overrides)
        assert e.key == key and says in str(e), (overrides, str(e))
    assert set(config.team_policies()) == {"nats", "point", "rnd", "rsi", "star", "cast"}
    run = build("team=ground_aerial", "policy=rsi", "J=3")  # what a team runs
    assert run.J == run.spec.J == 3


# ---------------------------------------------------------------- outputs' needs first


def test_render_that_cannot_be_drawn_refused_before_any_work(build, sim, tmp_path, capsys):
    """`nats-sim team=ground_aerial render=true`: computed the whole run, then a 26-31-line
    traceback, results.npz and recovery.png left without summary.json, the same on every
    rerun. Now one line before any work, the folder empty; a sensor that cannot draw
    (Sensor.render None) alike."""
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        sim(*TINY, "team=ground_aerial", "render=true", out=out)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        "nats-sim: error: invalid config: render=True; allowed: false with a team"
    )
    assert "\n" not in err
    assert not (out.exists() and RESULT_FILES & set(os.listdir(out)))
    e = refused(build, "render=true", "sensing.kind=noisy_nodraw")
    assert e.key == "render" and "Sensor.render is None" in str(e)
    assert build("render=true").spec.sensing == "pyramid"  # the built-ins draw


@pytest.fixture(autouse=True)
def nodraw(tmp_path_factory, monkeypatch):
    """A user's sensor that cannot draw: the disc sensor with render None."""
    folder = tmp_path_factory.getbasetemp() / "nodraw"
    folder.mkdir(exist_ok=True)
    (folder / "noisy_nodraw.py").write_text(
        "import disc_sensor\n\n\ndef make(spec, grid, visibility=None):\n"
        "    return disc_sensor.make(spec, grid, visibility)._replace(render=None)\n"
    )
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.syspath_prepend(os.path.join(os.path.dirname(__file__), "..", "examples"))


# ---------------------------------------------------------------- the Python API


def test_python_api_refuses_bad_arguments_naming_the_field():
    """14-52-line tracebacks (TypeError, IndexError, ZeroDivisionError) before, or
    silently truncated, coerced, or blamed on the policy; one ConfigError now."""
    import nats_jax
    from nats_jax import Spec

    P, small = nats_jax.make_params, dict(n1=5, n2=5, T=8, J=2)
    cases = [
        (lambda: nats_jax.make(Spec(T=12.7)), "T", "an integer (int) (Spec.T)"),
        (lambda: nats_jax.make(Spec(n1="5")), "grid.n1", "(Spec.n1)"),
        (lambda: nats_jax.make(Spec(J=2.0)), "J", "(Spec.J)"),
        (lambda: nats_jax.make(Spec(em_iters=2.5)), "sbl.em_iters", "(Spec.em_iters)"),
        (lambda: nats_jax.make(Spec(n1=5.0)), "grid.n1", "(Spec.n1)"),  # named sensing.kind
        (lambda: P(sigma2=[0.1, 0.2]), "noise.sigma2", "one finite number"),
        (lambda: P(k="2"), "k", "an integer"),
        (lambda: P(band_scale="149"), "noise.band_scale", "a list of numbers"),
        (lambda: nats_jax.run_cells(Spec(**small), [P(k=1)], [0], 0), "trials", ">= 1"),
        (lambda: nats_jax.run_cells(Spec(**small), [P(k=1)] * 2, [0], 2), "seed", "one seed per"),
        (lambda: nats_jax.run_cells(Spec(**small), [config.make_params(k=99)], [0], 2), "k",
         "[0, M=25]"),
        (lambda: nats_jax.run_cells(Spec(**small), [config.make_params(sigma2=-1.0)], [0], 2),
         "noise.sigma2", "> 0"),
    ]  # fmt: skip
    for call, key, says in cases:
        with pytest.raises(config.ConfigError) as e:
            call()
        assert e.value.key == key and says in str(e.value) and "\n" not in str(e.value), (
            key,
            str(e.value),
        )
    rnd = Spec(**small, policy="rnd")  # valid arguments run
    assert nats_jax.run_cell(rnd, P(k=1), 0, 1).records.full.shape == (1, 8)


# ---------------------------------------------------------------- smaller ones


def test_settings_that_would_run_as_if_unset(build, sim, tmp_path, capsys):
    """`reward.risk=1` on open ground and `noise.detect_threshold` at or above mu_s ran
    as if unset (or with every reading 0); now refused. A budget so small that no task
    ends said "every agent failed"; now it names the budget."""
    assert refused(build, "reward.risk=1").key == "reward.risk"
    e = refused(build, "noise.detect_threshold=1.0")
    assert e.key == "noise.detect_threshold" and "null or a number < mu_s=1" in str(e)
    build("noise.detect_threshold=0.5")
    s = sim(*TINY, "J=2", "policy=rnd", "sim.budget=0.1", out=tmp_path / "r")
    assert s["decisions_per_s"] is None
    assert (
        "no measurement completed: no task ended within sim.budget=0.1" in capsys.readouterr().out
    )


def test_aggregate_paired_with_a_missing_policy_writes_nothing(sim, tmp_path, capsys):
    """`aggregate D --paired rnd,nats` where D has no nats cell: table.csv and the figure
    were written before the refusal; now --out stays empty."""
    from nats_jax import aggregate as agg

    sim(*TINY, "J=2", "policy=rnd", out=tmp_path / "sweep" / "0")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        agg.main([str(tmp_path / "sweep"), "--out", str(tmp_path / "agg"), "--paired", "rnd,nats"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no cell has results of both policies" in err
    assert not (tmp_path / "agg").exists() or not os.listdir(tmp_path / "agg")


# ---------------------------------------------------------------- a result's parts agree


def test_summary_edited_by_hand_is_not_a_complete_result(sim, tmp_path, capsys):
    """A summary.json edited by hand (valid JSON) was taken as complete and skipped, and
    disagreed with results.npz. summary.json records a digest of results.npz and of
    itself (store.digest): the edited result is recomputed on rerun, and the
    aggregate skips it with a warning."""
    import json

    from nats_jax import aggregate as agg
    from nats_jax import store

    out = tmp_path / "sweep" / "0"
    sim(*TINY, "J=2", "policy=rnd", out=out)
    store.load_result(str(out))  # complete as written
    summary = json.loads((out / "summary.json").read_text())
    summary["full_recovery_at"] = {k: 1.0 for k in summary["full_recovery_at"]}
    (out / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(store.IncompleteResult, match="disagree with the digest"):
        store.load_result(str(out))
    capsys.readouterr()
    with pytest.raises(agg.AggregateError, match="no job results"):
        agg.load_jobs([str(tmp_path / "sweep")])
    assert "disagree with the digest" in capsys.readouterr().err
    again = sim(*TINY, "J=2", "policy=rnd", out=out)  # recomputed, not skipped
    assert "skipped" not in capsys.readouterr().out
    assert again["full_recovery_at"] != summary["full_recovery_at"]
    store.load_result(str(out))


# ---------------------------------------------------------------- environment and extras


def test_unknown_choices_and_missing_extras_one_line(monkeypatch, capsys):
    """What `cli()` checks before Hydra starts: unknown names of the team, noise and
    experiment groups (Hydra's 6-22 lines before), a sensor's own key without its +
    (Hydra's 4-line struct error), a non-numeric group_size, and options whose extra is
    not installed (`hydra.launcher.dispatch=ray` without ray: 19 lines; an Optuna
    sweeper without optuna: 11 lines with no word of the extra)."""
    from nats_jax import app

    def says(argv, text):
        with pytest.raises(SystemExit) as e:
            app._check_choices(argv)
        assert e.value.code == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and text in err, err

    says(["team=foo"], "invalid config: team=foo; allowed: ground4, ground_aerial, guts4")
    says(["noise=x"], "invalid config: noise=x; allowed: bands, fitted")
    says(
        ["-m", "experiment=paper_k5,nope"],
        "experiment=nope; allowed: cast_cost, cast_region, guts_field,",
    )
    says(["sensing.radius=3"], "a user's sensor's own keys are added with a +: +sensing.radius=3")
    says(["hydra.launcher.group_size=abc"], "group_size=abc; allowed: null or an integer >= 1")
    app._check_choices(["team=guts4", "noise=fitted", "experiment=paper_k5", "+sensing.radius=3",
                        "sensing.sides=[1,2]", "hydra.launcher.group_size=4"])  # fmt: skip
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec",
        lambda name, *a: None if name in app.EXTRAS else real(name, *a),
    )  # fmt: skip
    says(["hydra.launcher.dispatch=ray"], "needs the 'ray' extra, which is not installed: pip")
    says(["hydra/sweeper=optuna"], "needs the 'optuna' extra")
    assert app._experiment_sweeper(["experiment=tune_travel"])[-1] == "hydra/sweeper=optuna"


def test_platform_without_its_device_one_line(monkeypatch, capsys):
    """`JAX_PLATFORMS=cuda nats-sim` without a GPU: a 46-line bare AssertionError."""
    import jax

    from nats_jax import app

    monkeypatch.setenv("JAX_PLATFORMS", "cuda")

    def no_gpu():
        raise RuntimeError("Unable to initialize backend 'cuda'\\nmore")

    monkeypatch.setattr(jax, "devices", no_gpu)
    with pytest.raises(SystemExit) as e:
        app._check_platform()
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert (
        err.startswith("nats-sim: error: JAX_PLATFORMS=cuda: no such backend") and "\n" not in err
    )


def test_unwritable_visibility_cache_warns_and_runs(tmp_path, monkeypatch, capsys):
    """A terrain run with NATS_JAX_CACHE a regular file died with 35-37 lines; now one
    warning and the run goes on without the disk cache (as the XLA cache does)."""
    from nats_jax import terrain

    (tmp_path / "file").write_text("x")
    monkeypatch.setenv("NATS_JAX_CACHE", str(tmp_path / "file"))
    t = terrain.make_terrain(terrain.generate_height_map(0, (8, 8)), 5.0, 5.0)
    frac = terrain.cached_fraction(t)
    assert frac.shape == (t.M, t.M)
    err = capsys.readouterr().err.strip()
    assert (
        err.startswith("nats_jax: warning: cannot write the visibility cache") and "\n" not in err
    )


# ---------------------------------------------------------------- interrupts


@pytest.mark.subprocess
def test_ctrl_c_one_line_exit_130_nothing_partial(tmp_path):
    """Ctrl-C during a run printed a 61-236-line KeyboardInterrupt traceback, sometimes
    ended by SIGSEGV, and took up to 22 s to stop. Now: one line, exit 130 within a few
    seconds, no result files (app._stop_on_interrupt)."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    env = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")
    repo = os.path.join(os.path.dirname(__file__), "..")
    args = ["T=4000", "trials=64", "grid.n1=6", "grid.n2=6", "k=1", "J=2", "progress=false"]
    p = subprocess.Popen(
        [sys.executable, "-m", "nats_jax", *args, f"hydra.run.dir={out}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=repo,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not (out / ".hydra").exists() and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.2)
    time.sleep(2)  # building, compiling or running the cell
    assert p.poll() is None, p.communicate()
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert time.monotonic() - t0 < 10
    assert p.returncode == 130, err
    assert err.strip() == "nats-sim: interrupted (Ctrl-C): stopped; finished results are kept"
    assert not {"results.npz", "summary.json", "recovery.png"} & set(os.listdir(out))
    assert not [f for f in os.listdir(out) if f.startswith(".tmp")]


# ---------------------------------------------------------------- requests beyond the machine


def test_huge_requests_refused_with_an_estimate(build, monkeypatch):
    """`T=10000000` or `trials=10000000` on a 7 x 7 grid: no refusal, no estimate,
    nothing printed for minutes. Now refused before any work past sim.max_decisions,
    with the time it would take; the records' guard (checked first) compares with free
    memory."""
    e = refused(build, "T=10000000", "trials=4000", "sim.max_decisions=1e12")
    assert e.key == "trials" and "of free memory" in str(e)
    assert 0 < config.available_mb() <= os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    monkeypatch.setattr(config, "available_mb", lambda: 1e9)  # a machine that holds them
    e = refused(build, "grid.n1=7", "grid.n2=7", "T=10000000", "trials=40")
    assert e.key == "T" and "sim.max_decisions=1e+08" in str(e) and "44 minutes" in str(e)
    e = refused(build, "grid.n1=7", "grid.n2=7", "T=128", "trials=10000000")
    assert e.key == "trials" and "2.4 hours" in str(e)


def test_a_state_of_another_spec_is_refused():
    """`nats_jax.make(spec_T20).run` and `.step` given the State of a T = 12 spec whose
    variant keeps the history (latency > 0: (T, ...) buffers): one ConfigError naming
    the state, since its arrays would be read with the other shapes; the spec's own
    State passes. Where the variant keeps no T axis (no latency), a T = 12 trial's
    State is also a valid State of the T = 20 trial (the same events so far) and runs.
    Traced only (eval_shape): nothing compiles."""
    import jax

    import nats_jax
    from nats_jax.types import Spec

    key = jax.random.PRNGKey(0)
    params = nats_jax.make_params(k=1, latency=0.5)
    env12 = nats_jax.make(Spec(n1=5, n2=4, J=2, T=12, policy="rnd"), params)
    env20 = nats_jax.make(Spec(n1=5, n2=4, J=2, T=20, policy="rnd"), params)
    s12 = jax.eval_shape(env12.init, key, params)
    jax.eval_shape(lambda s: env12.run(s, params, 2), s12)  # its own spec's state
    jax.eval_shape(lambda s: env12.step(s, params), s12)
    for call in (lambda s: env20.run(s, params, 2), lambda s: env20.step(s, params)):
        with pytest.raises(config.ConfigError, match=r"^invalid config: state=.*T=20"):
            jax.eval_shape(call, s12)
    pooled = nats_jax.make_params(k=1)
    short = nats_jax.make(Spec(n1=5, n2=4, J=2, T=12, policy="rnd"), pooled)
    long = nats_jax.make(Spec(n1=5, n2=4, J=2, T=20, policy="rnd"), pooled)
    jax.eval_shape(lambda s: long.run(s, pooled, 2), jax.eval_shape(short.init, key, pooled))


# ---------------------------------------------------------------- settings nothing reads
# Each of these used to run, exit 0 and be stored in summary.json as if it took effect.
# `config.check_readers` refuses a key's value other than its default where no part of
# the run reads it (schema.READ_BY); the rest are rules across keys (`_check_unused`).

NOBODY = "nothing in this run reads it; read with"
UNREAD = [
    (["reward.cost=0.5"], "reward.cost", f"{NOBODY} policy=cast and sim.speed set"),
    (["policy=rnd", "reward.cost=0.5", "sim.speed=2"], "reward.cost", NOBODY),
    (["policy=cast", "reward.cost=0.5"], "reward.cost", "the cost cannot price travel"),
    (["cast.simulations=8"], "cast.simulations", f"32 (the default): {NOBODY} policy=cast"),
    (["policy=ig", "cast.depth=2"], "cast.depth", f"{NOBODY} policy=cast"),
    (["world.max_steps=5"], "world.max_steps", f"{NOBODY} world.motion=walk"),
    (["metrics.ospa_cutoff=2"], "metrics.ospa_cutoff", f"{NOBODY} world.motion=walk"),
    (["world.move_rate=0.1"], "world.move_rate", f"{NOBODY} world.motion=walk"),
    (["policy=rnd", "reward.normalize=ptp"], "reward.normalize", "mean (the default): "),
    (["reward.threat_prior=0.2"], "reward.threat_prior", "policy=star, or nats / nats_flat"),
    (["policy=point", "reward.alpha=0.3"], "reward.alpha", f"{NOBODY} policy=nats, nats_flat"),
    (["policy=bints", "sbl.gamma0=1e4"], "sbl.gamma0", NOBODY),
    (["policy=ig", "sbl.binarize=false"], "sbl.binarize", NOBODY),
    (["sim.mode=sync", "sim.J_max=8"], "sim.J_max", f"{NOBODY} sim.mode=async"),
    (["terrain.seed=3"], "terrain.seed", f"{NOBODY} terrain.kind=generated"),
    (["objective.at=3"], "objective.at", f"{NOBODY} objective.metric set"),
    (["noise=fitted", "noise.sigma2=0.01"], "noise.sigma2", "noise.samples null"),
    (["sensing=region", "noise.band_scale=[1,2,3]"], "noise.band_scale", "depth bands"),
    # rules across keys
    (["policy=cast", "cast.depth=1000", "cast.simulations=8"], "cast.depth",
     "an integer in [1, cast.simulations=8]"),
    (["world.motion=walk", "world.max_steps=0"], "world.max_steps",
     "an integer >= 1 with world.motion=walk"),
]  # fmt: skip


@pytest.mark.parametrize("overrides,key,says", UNREAD, ids=[" ".join(o) for o, _, _ in UNREAD])
def test_a_setting_nothing_reads_is_refused(build, overrides, key, says):
    e = refused(build, *overrides)
    assert e.key == key and says in str(e), str(e)


READ = [
    ["policy=cast", "reward.cost=0.5", "sim.speed=2", "cast.simulations=8", "cast.depth=8"],
    ["world.motion=walk", "world.move_rate=0.1", "world.max_steps=5", "metrics.ospa_cutoff=2"],
    ["world.motion=walk", "world.move_rate=0"],  # a walk at rate 0 is documented (no motion)
    ["policy=nats_exact", "reward.normalize=ptp", "reward.alpha=0.3"],
    ["policy=star", "reward.threat_prior=0.2"],
    [
        "policy=nats",
        "reward.threat_prior=0.2",
        "reward.risk=1",
        "terrain.kind=generated",
        "terrain.fine_size=1",
    ],
    ["policy=rnd", "sbl.gamma0=1e4", "sim.J_max=8"],
    ["noise=fitted"],  # its sigma2 and band_scale null: replaced by the fit, not set
    ["terrain.kind=generated", "terrain.fine_size=1", "terrain.seed=3"],
    ["policy.name=ucb_search", "reward.cost=0.5"],  # a user's policy may read any key
]


@pytest.mark.parametrize("overrides", READ, ids=[" ".join(o) for o in READ])
def test_a_setting_something_reads_runs(build, overrides):
    build(*overrides)


# ---------------------------------------------------------------- the API checks from the schema


SPEC_CASES = [
    # The first used to fail when traced with no key named, the second to run
    (dict(policy="cast", cast_simulations=2.5), "cast.simulations", "an integer (int)"),
    (dict(policy="cast", cast_depth=1.5), "cast.depth", "an integer (int) (Spec.cast_depth)"),
    (dict(policy="cast", cast_simulations="8"), "cast.simulations", "(Spec.cast_simulations)"),
    (dict(normalize=None), "reward.normalize", "a non-empty name (str) (Spec.normalize)"),
    # and every field by its key's rule (range, choices), as the CLI checks it
    (dict(normalize="range"), "reward.normalize", "mean, ptp (Spec.normalize)"),
    (dict(policy="cast", cast_simulations=0), "cast.simulations", "an integer in [1, 10000]"),
    (dict(max_steps=-1), "world.max_steps", "an integer in [0, 100] (Spec.max_steps)"),
    (dict(forget=-1.0), "sbl.forget", "null (off) or a time > 0 (Spec.forget)"),
    (dict(mode="batch"), "sim.mode", "async, sync (Spec.mode)"),
    (dict(cell_size=0.0), "grid.cell_size", "a number > 0 (Spec.cell_size)"),
    (dict(J=2**40), "J", "an integer (int) in [-2147483648, 2147483647] (Spec.J)"),
    # a Spec field nothing reads, as the CLI refuses it
    (dict(cast_simulations=8), "cast.simulations", f"{NOBODY} policy=cast"),
    (dict(policy="cast", cast_depth=9, cast_simulations=8), "cast.depth",
     "[1, cast.simulations=8]"),
]  # fmt: skip


@pytest.mark.parametrize("fields,key,says", SPEC_CASES, ids=[str(f) for f, _, _ in SPEC_CASES])
def test_make_checks_every_spec_field_from_the_schema(fields, key, says):
    import nats_jax
    from nats_jax import Spec

    with pytest.raises(config.ConfigError) as e:
        nats_jax.make(Spec(**{"n1": 5, "n2": 5, "T": 8, "J": 2, **fields}))
    assert e.value.key == key and says in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_params_that_contradict_the_spec_are_refused_by_make_run_and_step():
    """`make(spec, params)` refuses params a spec's choices leave unread (as the CLI);
    `run` and `step` of an Env made already refuse them at once where they are concrete
    (a move rate in a static world; latency with nats_track in async mode) and flag the
    trial where they are traced (checks.STATIC, refused after the run by checks.refuse).
    Nothing compiles but the flag's one small function."""
    import jax
    import numpy as np

    import nats_jax
    from nats_jax import Spec, checks

    P, small = nats_jax.make_params, dict(n1=5, n2=5, T=8, J=2)
    with pytest.raises(config.ConfigError, match="reward.cost=0.5; allowed: 0.0 "):
        nats_jax.make(Spec(**small), P(k=1, cost=0.5))
    with pytest.raises(config.ConfigError, match="world.move_rate"):
        nats_jax.make(Spec(**small), P(k=1, move_rate=0.1))
    key = jax.random.PRNGKey(0)
    env = nats_jax.make(Spec(**small, policy="rnd"), P(k=1))
    s = env.init(key, P(k=1))
    moving = P(k=1, move_rate=0.1)
    for call in (
        lambda: env.step(s, moving),
        lambda: env.run(s, moving, 2),
        lambda: env.init(key, moving),
    ):
        with pytest.raises(
            config.ConfigError,
            match=f"world.move_rate=0.1; allowed: 0.0 .*{NOBODY} world.motion=walk",
        ):
            call()  # fmt: skip
    track = Spec(**small, policy="nats_track", motion="walk")
    tenv = nats_jax.make(track, P(k=1, move_rate=0.1))
    ts = tenv.init(key, P(k=1, move_rate=0.1))
    with pytest.raises(
        config.ConfigError, match="sim.latency=0.5; allowed: 0 with policy=nats_track in async"
    ):
        tenv.step(ts, P(k=1, move_rate=0.1, latency=0.5))  # fmt: skip
    flag = jax.jit(lambda p: checks.against(np.zeros(4, np.int32), env.spec, "history", p))(moving)
    assert int(flag[0]) == checks.STATIC
    with pytest.raises(
        checks.ActionError, match="trial 0 ran with params that contradict its spec"
    ):
        checks.refuse(env.spec, np.asarray(flag)[None])
    late = jax.jit(lambda p: checks.against(np.zeros(4, np.int32), track, "history", p, True))
    assert int(late(P(k=1, latency=0.5))[0]) == checks.STATIC
    assert int(late(P(k=1, move_rate=0.1))[0]) == checks.OK  # the walk reads its rate
