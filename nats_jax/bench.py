"""Benchmark: agent decisions per second after warm-up, compile time apart.

    python -m nats_jax.bench [--trials 1024] [--repeats 3] [--policies nats,...] [key=value ...]
    python -m nats_jax.bench --numpy 8          # also model §10's NumPy loop, same run
    python -m nats_jax.bench --env --trials 256 # random actions through make_env vs rnd
    python -m nats_jax.bench --compile --policies nats,rnd --trials 256  # compile profile
    python -m nats_jax.bench --stages grid.n1=64 grid.n2=64 --trials 64
    python -m nats_jax.bench --scaling          # the README's scaling table
    python -m nats_jax.bench --scaling region   # region sensing, 8 x 8 to 32 x 32
    python -m nats_jax.bench --study noise.sigma2=0.005,0.01 trials=32   # a sweep's time

Overrides use the app's config keys (e.g. `k=1 J=8 grid.n1=32`). Every run records
recovery after every measurement, as the app does. Peak memory is the process's
maximum resident set size (`--scaling` runs each row in a fresh process for that).
The persistent compilation cache is not used here: compile times are cold.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

# --scaling: (grid side, trials) for NATS, and the grids every policy runs on.
SCALING_NATS = [(8, 1024), (16, 1024), (32, 256), (64, 64), (128, 16)]
SCALING_ALL = [(16, 1024), (64, 64)]
# --scaling region: (grid side, sensing.sides, T, trials), region NATS async J = 4, k = 5.
SCALING_REGION = [
    (8, [1, 2, 4, 8], 64, 256),
    (16, [1, 2, 4, 8], 128, 256),
    (32, [1, 2, 4, 8, 16], 256, 32),
]


def _compose(overrides: list[str], trials: int):
    import jax
    from hydra import compose, initialize_config_module

    from nats_jax import config as config_mod
    from nats_jax.app import _policy_overrides

    overrides = _policy_overrides(overrides)  # `policy=mylab.policy`, as nats-sim reads it
    with initialize_config_module("nats_jax.conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides + [f"trials={trials}"])
    jax.config.update("jax_enable_x64", cfg.precision == "float64")
    run = config_mod.build(cfg)
    return cfg, run.spec, run.params


def bench_cell(overrides: list[str], trials: int, repeats: int, numpy_trials: int = 0) -> dict:
    import jax

    from nats_jax.runner import run_cell

    cfg, spec, params = _compose(overrides, trials)
    first = run_cell(spec, params, int(cfg.seed), trials)  # compiles, then runs once
    runs = [run_cell(spec, params, int(cfg.seed) + 1 + r, trials).run_s for r in range(repeats)]
    run_s = statistics.median(runs)
    out = {
        "policy": spec.policy,
        "grid": f"{spec.n1}x{spec.n2}",
        "k": int(cfg.k),
        "J": spec.J,
        "T": spec.T,
        "mode": spec.mode,
        "trials": trials,
        "decisions": first.decisions,
        "compile_s": round(first.compile_s, 3),
        "run_s_median": round(run_s, 4),
        "decisions_per_s": round(first.decisions / run_s),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "device": str(jax.devices()[0]),
        "devices": jax.local_device_count(),
        "precision": cfg.precision,
    }
    if numpy_trials:
        out["numpy_decisions_per_s"] = round(numpy_rate(cfg, spec, numpy_trials))
        out["speedup_vs_numpy"] = round(out["decisions_per_s"] / out["numpy_decisions_per_s"], 1)
    return out


def compile_profile(overrides: list[str], trials: int) -> dict:
    """One cell's compile, split: trace, lower and XLA compile of the program's init and
    run (`programs.jitted`, as `programs.program` builds them; cold, no compilation cache),
    and the run program's size in kernels by the module and by the loop's phase that
    wrote them (`nats_jax.hlo.profile`)."""
    import jax

    from nats_jax import hlo, programs

    cfg, spec, params = _compose(overrides, trials)
    t0 = time.perf_counter()
    j = programs.jitted(spec, 1, trials, programs.stack_params([params]))
    out = {
        "policy": spec.policy,
        "grid": f"{spec.n1}x{spec.n2}",
        "J": spec.J,
        "T": spec.T,
        "mode": spec.mode,
        "sensing": spec.sensing,
        "trials": trials,
        "build_s": round(time.perf_counter() - t0, 3),
    }
    inputs = {"init": (j.keys, j.params)}
    for name, fn in (("init", j.init), ("run", j.run)):
        t = [time.perf_counter()]
        args = inputs[name]
        traced = fn.trace(*args)
        t.append(time.perf_counter())
        lowered = traced.lower()
        t.append(time.perf_counter())
        compiled = lowered.compile()
        t.append(time.perf_counter())
        for stage, a, b in zip(("trace", "lower", "compile"), t, t[1:]):
            out[f"{name}_{stage}_s"] = round(b - a, 3)
        if name == "init":  # the run's input (its shapes, from the trace's cache)
            inputs["run"] = (jax.eval_shape(fn, *args), j.params)
        prof = hlo.profile(compiled.as_text())
        out[f"{name}_kernels"] = prof["kernels"]
        if name == "run":
            out["module"] = dict(sorted(prof["module"].items(), key=lambda kv: -kv[1]))
            out["phase"] = dict(sorted(prof["phase"].items(), key=lambda kv: -kv[1]))
    out["total_s"] = round(time.perf_counter() - t0, 3)
    return out


def _compile_lines(r: dict) -> list[str]:
    head = f"{r['policy']:>10} {r['grid']} J={r['J']} T={r['T']} {r['mode']} {r['sensing']}"
    lines = [
        f"{head}: {r['total_s']:.2f} s to compiled (build {r['build_s']:.2f} s)",
        *(
            f"    {p:>4}: trace {r[p + '_trace_s']:.2f} s, lower {r[p + '_lower_s']:.2f} s, "
            f"compile {r[p + '_compile_s']:.2f} s, {r[p + '_kernels']} kernels"
            for p in ("init", "run")
        ),
    ]
    for what in ("module", "phase"):
        parts = ", ".join(f"{k} {v}" for k, v in r[what].items())
        lines.append(f"    run kernels by {what}: {parts}")
    return lines


def env_rate(overrides: list[str], trials: int, repeats: int, auto_reset: bool = False) -> dict:
    """Decisions/s of a vmapped random-action rollout through `make_env` (T valid actions
    drawn uniformly per trial by `env.random_action`, `step_env`, or `step`
    with its auto-reset), trials sharded over the host devices as the runner does;
    beside the closed loop's rate for rnd on the same cell."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from nats_jax.env import make_env
    from nats_jax.simulate import trial_keys

    ov = [o for o in overrides if not o.startswith("policy=")] + ["policy=rnd"]
    closed = bench_cell(ov, trials, repeats)
    cfg, spec, params = _compose(ov, trials)
    env = make_env(spec, params)
    step = env.step if auto_reset else env.step_env

    def rollout(key):
        obs, es = env.reset(key, params)

        def body(c, k):
            obs, es = c
            obs, es, r, done, _ = step(k, es, env.random_action(k, obs), params)
            return (obs, es), r

        ks = jax.random.split(jax.random.fold_in(key, 1), spec.T)
        (_, es), r = jax.lax.scan(body, (obs, es), ks)
        return r.sum(), es.loop.done

    mesh = Mesh(jax.devices(), ("t",))
    fn = jax.jit(jax.vmap(rollout))
    put = lambda seed: jax.device_put(  # noqa: E731
        trial_keys(seed, trials), NamedSharding(mesh, PartitionSpec("t"))
    )
    t0 = time.perf_counter()
    jax.block_until_ready(fn(put(int(cfg.seed))))
    compile_s = time.perf_counter() - t0
    runs = []
    for r in range(repeats):
        keys = put(int(cfg.seed) + 1 + r)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(keys))
        runs.append(time.perf_counter() - t0)
    run_s = statistics.median(runs)
    rate = round(trials * spec.T / run_s)
    return {
        "grid": f"{spec.n1}x{spec.n2}",
        "J": spec.J,
        "T": spec.T,
        "trials": trials,
        "step": "step" if auto_reset else "step_env",
        "env_decisions_per_s": rate,
        "env_first_call_s": round(compile_s, 2),
        "closed_loop_rnd_decisions_per_s": closed["decisions_per_s"],
        "ratio": round(rate / closed["decisions_per_s"], 3),
        "devices": jax.local_device_count(),
    }


def numpy_rate(cfg, spec, trials: int) -> float:
    """Decisions per second of model §10's plain NumPy loop on the same cell."""
    import numpy as np

    from nats_jax.numpy_loop import run_trial

    rng = np.random.default_rng(int(cfg.seed))
    t0 = time.perf_counter()
    for _ in range(trials):
        run_trial(
            rng,
            n1=spec.n1,
            n2=spec.n2,
            k=int(cfg.k),
            J=spec.J,
            T=spec.T,
            sigma2=float(cfg.noise.sigma2),
            band_scale=tuple(cfg.noise.band_scale),
        )
    return trials * spec.T / (time.perf_counter() - t0)


def stages(overrides: list[str], trials: int, repeats: int = 7) -> dict:
    """Microseconds per trial and event of each stage of one NATS event step, each timed
    alone as a jitted vmap over `trials` trials (on a state 40 events in), and of the
    whole step in its scan. Fused in the step, the stages overlap: the sum differs."""
    import jax
    import jax.numpy as jnp

    from nats_jax import reward, sbl
    from nats_jax.simulate import Completions, Simulator, make, trial_keys, visible_source

    _, spec, params = _compose(overrides, trials)
    sim = Simulator(spec, visible=visible_source(spec, params))
    loop = make(spec, params)  # the closed loop's step (its own Simulator, the same phases)
    pol = sim.policy
    keys = trial_keys(0, trials)
    point = jax.jit(jax.vmap(lambda k: loop.run(loop.init(k, params), params, 40)[0]))(keys)
    s = point.loop
    prec, hy = s.sums  # the pyramid's per-cell sums
    post = jax.vmap(lambda p, h: pol.belief(p, h, params))(prec, hy)

    def table(key, post, p, h):
        mu, var, gamma = post
        bt = sbl.binarize(sbl.thompson_diag(key, mu, var), params.mu_s)
        return (
            reward.delta_table(bt, p, h, gamma, pol.belief_var(params)),
            reward.current_error(bt, p, h, gamma),
        )

    tab, cur = jax.vmap(table)(keys, post, prec, hy)
    view_sum = reward.make_view_sum(pol.table, sim.grid, tab.shape[-1])
    L = jax.vmap(view_sum)(tab) + cur[:, None]
    agent0 = jnp.int32(0)  # NATS's mask and metres, as its decision reads them
    valid = pol.sensor.valid_actions(agent0, spec.start_cell, params)
    dist = lambda p: pol.sensor.travel(agent0, p, None, params)[0]  # noqa: E731

    def deliver(s):
        key = jax.random.PRNGKey(1)
        done = sim._measure(key, s, 0, s.finish[0], params)
        done = jax.tree.map(lambda x: x[None], done)
        one = Completions(
            agent=jnp.zeros(1, jnp.int32), live=jnp.ones(1, bool), time=s.finish[:1],
            key=key[None], motion=key[None], row=s.done[None], n_done=None,
        )  # fmt: skip
        return sim._deliver(s, *done, one, params)[0]

    def scan16(p):
        return loop.run(p, params, 16, 40)

    parts = {
        "posterior (SBL, 30 EM)": (jax.vmap(lambda p, h: pol.belief(p, h, params)), prec, hy),
        "record (estimate, metrics)": (
            jax.vmap(
                lambda x, b, st: sim._record(st, x, st.clip, b, 0, 1.0, params, True, st.beta)
            ),
            s.sums,
            post,
            s,
        ),
        "reward table (sample, delta)": (jax.vmap(table), keys, post, prec, hy),
        "view sum": (jax.vmap(view_sum), tab),
        "choice": (
            jax.vmap(
                lambda L, p: reward.choose_travel(
                    L, lambda: dist(p), valid, params.alpha, params.radius
                )
            ),
            L,
            s.pos[:, 0],
        ),
        "measure and deliver": (jax.vmap(deliver), s),
        "whole event step": (jax.vmap(scan16), point),
    }
    out = {}
    for name, (f, *args) in parts.items():
        f = jax.jit(f)
        jax.block_until_ready(f(*args))
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            ts.append(time.perf_counter() - t0)
        out[name] = min(ts) / trials * 1e6 / (16 if name == "whole event step" else 1)
    return out


def scaling(repeats: int, log=print) -> list[dict]:
    """The default policy (NATS) over SCALING_NATS and every other built-in over
    SCALING_ALL, each row in a fresh process (its own compile and peak RSS)."""
    from nats_jax import schema
    from nats_jax.policies import available  # every built-in (conf/policy/), none by hand

    first = schema.DEFAULTS.policy.name
    rows = [(first, g, n) for g, n in SCALING_NATS]
    rows += [(p, g, n) for g, n in SCALING_ALL for p in available() if p != first]
    out = []
    for pol, g, n in rows:
        cmd = [
            sys.executable,
            "-m",
            "nats_jax.bench",
            "--json",
            "--trials",
            str(n),
            "--repeats",
            str(repeats),
            f"policy={pol}",
            f"grid.n1={g}",
            f"grid.n2={g}",
        ]
        res = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
        if res.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-2000:]}")
        r = json.loads(res.stdout.strip().splitlines()[-1])
        r["us_per_decision_per_cell"] = round(1e6 / r["decisions_per_s"] / (g * g), 4)
        log(_line(r))
        out.append(r)
    return out


def scaling_region(repeats: int, log=print) -> list[dict]:
    """Region NATS over SCALING_REGION (8 x 8 to 32 x 32), each row in a fresh process;
    us_per_decision_per_cell as in `scaling`."""
    out = []
    for g, sides, T, n in SCALING_REGION:
        cmd = [sys.executable, "-m", "nats_jax.bench", "--json", "--trials", str(n)]
        cmd += ["--repeats", str(repeats), "sensing=region", f"grid.n1={g}", f"grid.n2={g}"]
        cmd += [f"sensing.sides=[{','.join(map(str, sides))}]", f"T={T}"]
        res = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
        if res.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-2000:]}")
        r = json.loads(res.stdout.strip().splitlines()[-1])
        r["sides"] = sides
        r["us_per_decision_per_cell"] = round(1e6 / r["decisions_per_s"] / (g * g), 4)
        log(_line(r) + f" sides={sides}")
        out.append(r)
    return out


STUDY_STAGES = {
    "start-up": "imports, Hydra's set-up of the sweep (until the first batch is checked)",
    "composition": "the cells' configs (sweeper and launcher)",
    "check": "validation, resume check and grouping of the cells",
    "compile": "tracing and compiling the programs (or waiting for them)",
    "simulation": "running them",
    "writing": "the cells' jobs: results, summary, .hydra",
    "other": "the rest (aggregation callback, ...)",
}


def study(args: list[str], t0: float) -> dict:
    """Runs the multirun `nats-sim -m ARGS` in this process and splits its wall time (from
    t0, this process's start) into STUDY_STAGES; seconds by stage, plus cells and the
    per-cell time outside compile and simulation."""
    import tempfile

    from hydra_plugins.nats_jax_launcher import timing
    from nats_jax import app

    if not any(a.startswith("hydra.sweep.dir=") for a in args):
        args = [*args, f"hydra.sweep.dir={tempfile.mkdtemp(prefix='nats-study-')}"]
    argv, sys.argv[1:] = sys.argv[1:], ["-m", "progress=false", *args]
    try:
        app.cli()
    except SystemExit as e:  # Hydra's main exits 0 after a multirun
        if e.code:
            raise
    finally:
        sys.argv[1:] = argv
    wall = time.perf_counter() - t0
    st = timing.STUDY
    out = {
        "start-up": st.get("first", t0) - t0,
        "composition": st["compose"],
        "check": st["check"],
        "compile": st["compile"],
        "simulation": st["run"],
        "writing": st["jobs"],
    }
    out["other"] = wall - sum(out.values())
    cells = int(st["cells"])
    from nats_jax import programs

    out.update(
        wall=wall,
        cells=cells,
        programs=len(programs._PROGRAMS),  # compiled (init, run) pairs: one per group shape
        compile_threads=st["compile_threads"],
        ms_per_cell_outside=1e3 * (wall - st["compile"] - st["run"] - out["start-up"]) / cells,
        # the launcher thread's CPU in composition, check and writing, per cell: the
        # per-cell cost a busy machine does not inflate
        cpu_ms_per_cell=1e3 * sum(st[f"{s}_cpu"] for s in ("compose", "check", "jobs")) / cells,
    )
    return out


def _study_lines(r: dict) -> list[str]:
    lines = [f"{r['cells']} cells, {r['programs']} programs, {r['wall']:.1f} s wall:"]
    for stage, what in STUDY_STAGES.items():
        lines.append(f"  {stage:>11}: {r[stage]:7.2f} s  {what}")
    if r["compile_threads"]:
        lines.append(f"  compile threads: {r['compile_threads']:.2f} s of compiling, side by side")
    lines.append(
        f"  per cell outside start-up, compile and simulation: {r['ms_per_cell_outside']:.1f} ms"
        f" wall, {r['cpu_ms_per_cell']:.1f} ms CPU (composition, check, writing)"
    )
    return lines


def _line(r: dict) -> str:
    extra = ""
    if "numpy_decisions_per_s" in r:
        extra = f"; NumPy loop {r['numpy_decisions_per_s']:,} decisions/s, {r['speedup_vs_numpy']}x"
    return (
        f"{r['policy']:>9} {r['grid']} k={r['k']} J={r['J']} T={r['T']} {r['mode']} "
        f"trials={r['trials']}: {r['decisions_per_s']:>9,} decisions/s "
        f"(median run {r['run_s_median']:.3f} s), compile {r['compile_s']:.2f} s, "
        f"peak RSS {r['peak_rss_mib']} MiB [{r['device']} x{r['devices']}, "
        f"{r['precision']}]{extra}"
    )


SCALINGS = {"pyramid": scaling, "region": scaling_region}  # --scaling's tables


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line: argparse's would add the 9-line usage
        self.exit(2, f"{self.prog}: error: {message} (--help lists the options)\n")


def _count(low: int):
    """argparse type: an integer >= low."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is None or n < low:
            raise argparse.ArgumentTypeError(f"{text!r}; allowed: an integer >= {low}")
        return n

    return parse


def main(argv: list[str] | None = None):
    t0 = time.perf_counter()
    ap = _Parser(prog="python -m nats_jax.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=_count(1), default=1024)
    ap.add_argument("--repeats", type=_count(1), default=3)
    ap.add_argument("--policies", default=None, help="comma-separated; default: the config's")
    ap.add_argument(
        "--numpy",
        type=_count(0),
        default=0,
        metavar="N",
        help="also time model §10's NumPy loop over N trials of the same cell",
    )
    ap.add_argument("--stages", action="store_true", help="stage profile of one NATS event")
    ap.add_argument(
        "--env",
        nargs="?",
        const="step_env",
        choices=["step_env", "step"],
        help="a random-action rollout through make_env (step: with the auto-reset) "
        "beside the closed loop's rnd",
    )
    ap.add_argument(
        "--scaling",
        nargs="?",
        const="pyramid",
        choices=list(SCALINGS),
        help="the README's scaling table (region: region sensing, 8 x 8 to 32 x 32)",
    )
    ap.add_argument(
        "--study",
        action="store_true",
        help="run the multirun `nats-sim -m OVERRIDES` and split its wall time by stage",
    )
    ap.add_argument(
        "--compile",
        action="store_true",
        help="per cell: trace, lower and compile times and the program's kernels by component",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON line per cell")
    ap.add_argument("overrides", nargs="*", help="config overrides key=value")
    args = ap.parse_args(argv)
    from hydra.errors import HydraException

    from nats_jax import app
    from nats_jax.schema import ConfigError

    def refuse(why: str):
        ap.exit(2, f"{ap.prog}: error: {why}\n")

    for arg in args.overrides:  # --study's go to nats-sim, which checks them itself
        if arg.partition("=")[0].lstrip("+") == "trials" and not args.study:
            refuse(f"{arg}: set the trials with --trials N (it replaces an override trials=)")
        why = None if args.study else app.grammar_error(arg)
        if why is not None:
            refuse(why)
    try:
        _run(args, t0)
    except (ConfigError, HydraException) as e:  # a bad override: one line, not a traceback
        refuse(" ".join(str(e).split()))


def _run(args, t0: float):
    """What main's parsed arguments ask for, printed."""
    import nats_jax

    nats_jax.use_host_devices()  # before JAX starts: one CPU host device per core
    os.environ["NATS_JAX_COMPILE_CACHE"] = "off"  # cold compile times (subprocesses too)
    import logging

    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)
    if args.study:
        r = study(args.overrides, t0)
        print(json.dumps(r) if args.json else "\n".join(_study_lines(r)))
        return
    if args.scaling:
        rows = SCALINGS[args.scaling](args.repeats)
        if args.json:
            print(json.dumps(rows))
        return
    if args.env:
        r = env_rate(args.overrides, args.trials, args.repeats, args.env == "step")
        print(json.dumps(r))
        return
    if args.stages:
        prof = stages(args.overrides, args.trials)
        for name, us in prof.items():
            print(f"{name:>30}: {us:9.2f} us per trial and event")
        return
    policies = args.policies.split(",") if args.policies else [None]
    for pol in policies:
        ov = list(args.overrides) + ([f"policy={pol}"] if pol else [])
        if args.compile:
            r = compile_profile(ov, args.trials)
            print(json.dumps(r) if args.json else "\n".join(_compile_lines(r)))
            sys.stdout.flush()
            continue
        r = bench_cell(ov, args.trials, args.repeats, args.numpy)
        print(json.dumps(r) if args.json else _line(r))
        sys.stdout.flush()


if __name__ == "__main__":
    main()
