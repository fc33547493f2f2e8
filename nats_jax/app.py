"""Hydra app `nats-sim`: runs one sweep cell (all trials, all agents, one compiled
program) and writes results.npz, summary.json and recovery.png in the run directory."""

from __future__ import annotations

import errno
import os
import sys
import time

import hydra
from omegaconf import DictConfig, OmegaConf

import nats_jax
from hydra_plugins.nats_jax_launcher import nats_local

CONFIG_PATH = "pkg://nats_jax.conf"


def _fail(msg: str):
    print(f"nats-sim: error: {msg}", file=sys.stderr)
    sys.exit(2)


def run(cfg: DictConfig, out_dir: str, multirun: bool = False) -> dict:
    """Validates cfg, runs the cell, writes the outputs into out_dir; returns the summary.
    multirun: the cell is one job of a sweep (no recovery.png unless `figure: true`)."""
    import logging

    for name in ("jax._src.xla_bridge", "matplotlib"):  # backend probes, font cache
        logging.getLogger(name).setLevel(logging.WARNING)
    import jax

    from nats_jax import config as config_mod

    # Settings are explicit per job: a worker process may have run another job before.
    jax.config.update("jax_enable_x64", cfg.get("precision", "float32") == "float64")
    from nats_jax import batch, store

    container = OmegaConf.to_container(cfg, resolve=True)
    try:
        run_ = batch.build(container)  # built already where a sweep checked the cell
    except config_mod.ConfigError as e:
        _fail(str(e))

    name = f"{run_.spec.policy} k={run_.k} J={run_.J}"
    # The folder's lock: a second process on the same sweep waits here for the cell
    # and then finds it complete instead of computing it again.
    why = store.unwritable(out_dir)
    if why is not None:
        _fail(f"cannot write to the run folder {out_dir}: {why}")
    try:
        if not store.lock(out_dir, wait=False):
            print(f"{name}: another process is computing {out_dir}; waiting for it", flush=True)
            store.lock(out_dir)
    except OSError as e:
        _fail(f"cannot write to the run folder {out_dir}: {e}")
    try:
        store.remove_stale_temporaries(out_dir)
        done = store.complete_result(out_dir, container)
        if done is not None and cfg.resume:
            print(f"{name}: complete result in {out_dir}, skipped (resume=false reruns it)")
            return done
        other = store.other_result(out_dir, container) if cfg.resume else None
        if other is not None:
            _fail(f"the run folder {out_dir} {other}")
        return _compute(cfg, run_, container, name, out_dir, multirun)
    finally:
        store.unlock(out_dir)


def _compute(cfg, run_, container: dict, name: str, out_dir: str, multirun: bool) -> dict:
    from nats_jax import batch, store
    from nats_jax.policies import PolicyError
    from nats_jax.runner import progress_bar, run_cell

    t_wall = time.perf_counter()
    res = batch.take(container)  # computed already by the batching launcher?
    if res is None:
        bar = progress_bar(cfg.progress, name)
        try:
            res = run_cell(
                run_.spec,
                run_.params,
                run_.seed,
                run_.trials,
                progress=bar,
                memory_mb=run_.memory_mb,
            )
        except PolicyError as e:  # users' code: a bad signature or action (nats_jax.checks)
            _fail(f"{name}: run refused, nothing written: {e}")
        if bar is not None:
            bar.close()
    summary, arrays = summarize(
        run_, res, container, time.perf_counter() - t_wall, store.provenance(), multirun
    )
    try:
        _write(cfg, run_, summary, arrays, out_dir)
    except OSError as e:  # a full disk, a folder made read-only meanwhile, ...
        try:
            store.discard_result(out_dir)
        except OSError:
            pass  # what stays is incomplete (no summary.json): never taken for a result
        why = write_error(e) if e.errno in ROOM else str(e)
        _fail(f"cannot write the result in {out_dir}: {why}; nothing was kept")
    _print_summary(summary, out_dir)
    return summary


def summarize(
    run_, res, config: dict, wall_s: float, provenance: dict, multirun: bool = False
) -> tuple[dict, dict]:
    """(summary, arrays) of a cell's result, no I/O: the summary.json dict and the
    results.npz arrays (per trial and measurement (trials, T), travel (trials, T, J),
    curves (T,)). run_: `config.Run`; res: `runner.CellResult`; config: the resolved
    config stored in the summary; wall_s and provenance are recorded as given; the
    pictures to draw follow config's `figure` (null: single runs only, not multirun)."""
    import jax
    import numpy as np

    from nats_jax import metrics, store

    figure = config.get("figure")
    pictures = (
        [store.PICTURE] + ([store.NOISE_PICTURE] if config["noise"].get("samples") else [])
        if (not multirun if figure is None else figure)
        else []
    )

    spec, params, J = run_.spec, run_.params, run_.J
    rec = jax.tree.map(np.asarray, res.records)
    full, partial = rec.full.astype(bool), rec.partial.astype(float)
    mean, se = metrics.mean_se(full)
    p_mean, p_se = metrics.mean_se(partial)
    summary = {
        "cell": {
            "policy": spec.policy,
            "k": run_.k,
            "J": J,
            "T": spec.T,
            "grid": [spec.n1, spec.n2],
            "sigma2": float(params.sigma2),
            "trials": run_.trials,
            "seed": run_.seed,
            "mode": spec.mode,
        },
        "full_recovery_at": {str(t): float(mean[t - 1]) for t in run_.report_T},
        "partial_recovery_at": {str(t): float(p_mean[t - 1]) for t in run_.report_T},
        "time_to_threshold": [
            metrics.time_to_threshold(full, float(thr), J) for thr in run_.thresholds
        ],
        "band_variances": [float(v) for v in np.asarray(params.band_var)],
        "travel_until_recovery": metrics.travel_until_recovery(full, rec.travel),
        "exposure": metrics.exposure(rec.exposure),
        # No rate where nothing ran (every agent failed before its first task ended).
        "decisions_per_s": res.decisions / res.run_s if (rec.agent >= 0).any() else None,
        "compile_s": res.compile_s,
        "run_s": res.run_s,
        "wall_s": wall_s,
        "provenance": provenance,
        "precision": run_.precision,
        "pictures": pictures,
        "config": config,
    }
    value = objective_value(config.get("objective"), rec.found, rec.travel, mean)
    if value is not None:
        summary["objective"] = value
    arrays = dict(
        full_recovery=full,
        found=rec.found,
        partial_recovery=partial,
        agent=rec.agent,
        action=rec.action,
        time=rec.time,
        travel=rec.travel,
        exposure=rec.exposure,
        full_mean=mean,
        full_se=se,
        partial_mean=p_mean,
        partial_se=p_se,
    )
    if rec.truth is not None:  # world.motion=walk: model §16's supports and metrics
        _moving(summary, arrays, rec, spec, config)
    return summary, arrays


def _moving(summary: dict, arrays: dict, rec, spec, config: dict):
    """OSPA and located per trial and measurement, the packed supports, and their
    second-half means in the summary (model §16)."""
    from nats_jax import metrics

    cutoff = float((config.get("metrics") or {}).get("ospa_cutoff", 3.0))
    est = rec.est if rec.est.ndim == 3 else rec.est[..., 0, :]  # both estimates: the policy's
    o, loc = metrics.support_metrics(rec.truth, est, spec.n1, cutoff)
    arrays.update(ospa=o, located=loc, truth=rec.truth, estimate=est)
    arrays.update(ospa_mean=o.mean(0), located_mean=loc.mean(0))
    summary["ospa_second_half"] = metrics.second_half(o)
    summary["located_second_half"] = metrics.second_half(loc)
    summary["ospa_cutoff"] = cutoff


def _write(cfg, run_, summary: dict, arrays: dict, out_dir: str):
    """The result files, each atomic; the old summary.json (the commit marker) goes first
    and the new one comes last, so a result is never half old and half new."""
    from nats_jax import config as config_mod
    from nats_jax import store

    spec, J = run_.spec, run_.J
    mean, se = arrays["full_mean"], arrays["full_se"]
    store.discard_result(out_dir)
    store.save_npz(os.path.join(out_dir, store.RESULTS), **arrays)
    if store.PICTURE in summary["pictures"]:
        from nats_jax import plots  # matplotlib: seconds to import, only where it draws

        store.atomic(
            os.path.join(out_dir, store.PICTURE),
            lambda tmp: plots.recovery_figure(
                {spec.policy: (mean, se)}, plots.cell_title(summary["cell"]), tmp, J=J
            ),
        )
    if store.NOISE_PICTURE in summary["pictures"]:
        from nats_jax import noise_model

        path = config_mod.samples_path(cfg.noise.samples)
        d, c, fitted = config_mod.fitted_noise(path, float(cfg.mu_s))
        store.atomic(
            os.path.join(out_dir, store.NOISE_PICTURE),
            lambda tmp: noise_model.plot_fit(d, c, fitted, tmp, mu_s=float(cfg.mu_s)),
        )
    if cfg.render:
        _render(spec, run_.params, run_.seed, J, out_dir)
    store.save_summary(out_dir, summary)


def _render(spec, params, seed: int, J: int, out_dir: str):
    """Animation and final frame of trial 0 (the same episode as in results.npz)."""
    from nats_jax import render, store
    from nats_jax.trace import trace_trial
    from nats_jax.world import make_grid

    tr = trace_trial(spec, params, seed, 0)
    heights = fine = None
    if spec.terrain is not None:
        from nats_jax.terrain import for_spec

        terrain = for_spec(spec.terrain)[0]
        heights, fine = terrain.heights, terrain.fine_size
    paths = store.atomic_files(
        out_dir,
        lambda tmp: render.render_episode(
            os.path.join(tmp, "episode"),
            grid=make_grid(spec.n1, spec.n2, spec.cell_size),
            beta=tr.beta,
            agent=tr.records.agent,
            action_cells=tr.cells,
            action_pos=tr.pos,
            mu=tr.mu,
            est=tr.est,
            J=J,
            heights=heights,
            fine_size=fine,
            title=f"{spec.policy}, trial 0",
            truth=tr.truth,
        ),
    )
    print("  episode: " + ", ".join(paths))


def _print_summary(s: dict, out_dir: str):
    c = s["cell"]
    print(
        f"{c['policy']} on {c['grid'][0]}x{c['grid'][1]}, k={c['k']}, J={c['J']}, "
        f"sigma2={c['sigma2']:g}, T={c['T']}, {c['trials']} trials, seed {c['seed']}"
    )
    print(
        "  mean full recovery: "
        + ", ".join(f"T={t}: {v:.3f}" for t, v in s["full_recovery_at"].items())
    )
    for tt in s["time_to_threshold"]:
        if tt["T"] is None:
            print(f"  recovery > {tt['threshold']}: not reached within T={c['T']}")
        else:
            band = f"[{tt['T_early']}, {tt['T_late'] if tt['T_late'] else '>' + str(c['T'])}]"
            print(
                f"  recovery > {tt['threshold']}: T={tt['T']} (SE band {band}), "
                f"time T/J={tt['time']:.2f}"
            )
    tr = s["travel_until_recovery"]
    if tr["found"]:
        se = f" (SE {tr['se']:.1f})" if tr["se"] is not None else ""
        print(
            f"  metres per agent until the first full recovery: {tr['mean']:.1f}{se}, "
            f"over the {tr['found']}/{tr['trials']} trials fully recovered at some T"
        )
    if "ospa_second_half" in s:  # model §16 (world.motion=walk)
        o, loc = s["ospa_second_half"], s["located_second_half"]
        print(
            f"  second half: mean OSPA {o['mean']:.3f} (SE {o['se']:.3f}, cutoff "
            f"{s['ospa_cutoff']:g}), located {loc['mean']:.3f} (SE {loc['se']:.3f})"
        )
    if s["decisions_per_s"] is None:
        budget = ((s.get("config") or {}).get("sim") or {}).get("budget")
        why = (
            f"no task ended within sim.budget={budget:g} (or every agent failed before)"
            if budget is not None
            else "every agent failed before its first task ended"
        )
        print(
            f"  no measurement completed: {why} "
            f"({s['run_s']:.2f} s run, {s['compile_s']:.2f} s compile)"
        )
    else:
        print(
            f"  {s['decisions_per_s']:,.0f} decisions/s after compile "
            f"({s['run_s']:.2f} s run, {s['compile_s']:.2f} s compile)"
        )
    files = [os.path.join(out_dir, "results.npz"), "summary.json", *s["pictures"]]
    print(f"  wrote {', '.join(files)}")


@hydra.main(config_path=CONFIG_PATH, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    nats_jax.use_host_devices()  # a launcher's fresh worker, before JAX starts

    hc = HydraConfig.get()
    summary = run(cfg, hc.runtime.output_dir, multirun=hc.mode == RunMode.MULTIRUN)
    return objective(summary, cfg, hc.runtime.output_dir)


def objective_value(goal, found, travel, full_mean) -> float | None:
    """Config `objective` of a cell's arrays (mean over trials): found_by_budget, the
    targets located within objective.at metres of travel per agent
    (`metrics.found_by_budget`); full_recovery, the mean full recovery at T =
    objective.at; None where no metric is set."""
    from nats_jax import metrics

    metric = (goal or {}).get("metric")
    if metric == "found_by_budget":
        return float(metrics.found_by_budget(found, travel, [goal["at"]])[0][0])
    if metric == "full_recovery":
        return float(full_mean[int(goal["at"]) - 1])
    return None


def objective(summary: dict, cfg, out_dir: str) -> float | None:
    """The value a job returns to its sweeper (config `objective`; an Optuna sweeper
    maximises or minimises it), computed with the result; a resumed cell's is read back,
    or computed from its results.npz where its summary has none."""
    goal = OmegaConf.to_container(cfg.objective) if cfg.get("objective") else None
    if not goal or goal.get("metric") is None:
        return None
    if summary.get("config", {}).get("objective") == goal and "objective" in summary:
        return summary["objective"]
    import numpy as np

    from nats_jax import store

    with np.load(os.path.join(out_dir, store.RESULTS)) as z:
        return objective_value(goal, z["found"], z["travel"], z["full_mean"])


def _policy_overrides(argv: list[str]) -> list[str]:
    """`policy=NAME` picks a file of the `policy` config group; where NAME (or one name
    of a swept list) is not a built-in, the override becomes `policy.name=NAME` (the
    built-ins' files hold nothing but their name), so `policy=mylab.policy` runs an
    external policy module and `policy=nats,mylab.policy` sweeps both. A bad name is
    then refused by config validation with one line. `sensing=NAME` alike: a user's
    sensor module becomes `sensing.kind=NAME`."""
    from nats_jax.policies import available
    from nats_jax.sensing import BUILTIN

    groups = {"policy": (available(), "name"), "sensing": (BUILTIN, "kind")}
    out = []
    for arg in argv:
        key, eq, value = arg.partition("=")
        if eq and key in groups and "(" not in value:  # leave sweep functions to Hydra
            names, field = groups[key]
            if any(v not in names for v in value.split(",")):
                arg = f"{key}.{field}={value}"
        out.append(arg)
    return out


def _check_output_dir(argv: list[str]):
    """A run or sweep folder that cannot be made or written fails here with one line
    (Hydra would fail with a traceback when it creates the folder)."""
    given = {
        key: value
        for key, _, value in (a.partition("=") for a in argv)
        if key in ("hydra.run.dir", "hydra.sweep.dir")
    }
    for key, folder in given.items() or [("the working folder", os.getcwd())]:
        if len(folder) >= 2 and folder[0] == folder[-1] and folder[0] in "'\"":
            folder = folder[1:-1]  # Hydra takes a quoted value without its quotes
        probe = os.path.abspath(folder)
        while not os.path.exists(probe):
            probe = os.path.dirname(probe)
        if not os.path.isdir(probe):
            _fail(f"cannot write to {key}={folder}: {probe} is a file, not a folder")
        if not os.access(probe, os.W_OK | os.X_OK):
            _fail(f"cannot write to {key}={folder}: {probe} is not writable")


def _check_keys(argv: list[str]):
    """An override of a key the schema does not know fails here with one line (Hydra
    would fail with its own error, exit 1, for `foo=1`, and accept `+sim.latncy=1`);
    users' own keys go under `extra.` (`+extra.tag=x`)."""
    from nats_jax import schema
    from nats_jax.config import unknown_allowed

    for arg in argv:
        key, eq, value = arg.partition("=")
        if not eq or arg.startswith("-"):
            continue  # flags (-m, --cfg job) and their values
        bare = key.lstrip("+~")
        if bare == "hydra" or bare.startswith("hydra.") or "/" in bare or "@" in bare:
            continue  # Hydra's own settings, group packages
        if bare != "experiment" and not schema.is_key(bare):  # groups are keys too
            _fail(f"invalid config: {bare}={value}; allowed: {unknown_allowed(bare)}")
        if bare.split(".")[0] == schema.EXTRA and not key.startswith("+"):
            _fail(f"{bare}: users' own keys are added with a +: +{arg}")


GROUPS = ("experiment", "noise", "team")  # config groups whose names Hydra would refuse
#                                         in 6-22 lines (policy and sensing: any module)
EXTRAS = {  # what an option needs installed: module -> the extra that installs it
    "ray": "ray",
    "submitit": "submitit",
    "hydra_plugins.hydra_optuna_sweeper": "optuna",
}


def _group_names(group: str) -> list[str]:
    import importlib.resources

    folder = importlib.resources.files("nats_jax.conf") / group
    names = (f.name[:-5] for f in folder.iterdir() if f.name.endswith(".yaml"))
    return sorted(n for n in names if not n.startswith("_"))  # _sweep: a shared base


def _check_choices(argv: list[str]):
    """Choices Hydra would refuse with a traceback-length error, one line each: an
    unknown name of a config group (`team=`, `noise=`, `experiment=`; every name of a
    swept list), a sensor's own key set without the + it needs, an option whose extra
    is not installed (`hydra.launcher.dispatch=ray|submitit`, an experiment's Optuna
    sweeper)."""
    import importlib.util

    sensing_keys = {"kind"}
    for name in _group_names("sensing"):
        sensing_keys |= set(_yaml_keys(f"sensing/{name}.yaml"))
    for arg in argv:
        key, eq, value = arg.partition("=")
        if not eq or arg.startswith("-") or "(" in value:
            continue  # flags, sweep functions
        if key in GROUPS:
            names = _group_names(key)
            bad = [v for v in value.split(",") if v not in names and v != "null"]
            if bad:
                _fail(f"invalid config: {key}={bad[0]}; allowed: {', '.join(names)}")
        if key.startswith("sensing.") and key.split(".", 1)[1] not in sensing_keys:
            _fail(f"{key}: a user's sensor's own keys are added with a +: +{arg}")
        if key == "hydra.launcher.group_size" and not (value == "null" or value.isdigit()):
            _fail(f"invalid config: {arg}; allowed: null or an integer >= 1")
        if key == "hydra.launcher.dispatch":
            module = {"ray": "ray", "submitit": "submitit"}.get(value)
            if module and importlib.util.find_spec(module) is None:
                _fail(_needs_extra(arg, module))
        if key in ("hydra/sweeper", "+hydra/sweeper") and value == "optuna":
            if importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None:
                _fail(_needs_extra(arg, "hydra_plugins.hydra_optuna_sweeper"))


def _needs_extra(arg: str, module: str) -> str:
    extra = EXTRAS[module]
    return (
        f"{arg} needs the {extra!r} extra, which is not installed: "
        f"pip install -e '.[{extra}]' (module {module} not found)"
    )


def _yaml_keys(rel: str) -> list[str]:
    import importlib.resources

    import yaml

    try:
        text = (importlib.resources.files("nats_jax.conf") / rel).read_text()
        data = yaml.safe_load(text) or {}
        return list(data.get("sensing") if isinstance(data.get("sensing"), dict) else data)
    except (OSError, yaml.YAMLError, AttributeError):
        return []


def _experiment_sweeper(argv: list[str]) -> list[str]:
    """An experiment's own sweeper (`override /hydra/sweeper: optuna` in its defaults,
    e.g. tune_travel) as the command-line choice `hydra/sweeper=...`: the primary
    config's `override hydra/sweeper: nats_basic` would otherwise win over it (Hydra
    keeps a primary config's override over an included config's). A sweeper given on
    the command line stays."""
    import importlib.resources

    import yaml

    if any(a.split("=")[0].lstrip("+") == "hydra/sweeper" for a in argv):
        return argv
    for arg in argv:
        key, eq, name = arg.partition("=")
        if key != "experiment" or not eq or "," in name:
            continue
        path = importlib.resources.files("nats_jax.conf") / "experiment" / f"{name}.yaml"
        try:
            defaults = (yaml.safe_load(path.read_text()) or {}).get("defaults") or []
        except (OSError, yaml.YAMLError):
            return argv  # Hydra reports a missing or broken experiment
        for entry in defaults:
            if isinstance(entry, dict) and "override /hydra/sweeper" in entry:
                return [*argv, f"hydra/sweeper={entry['override /hydra/sweeper']}"]
    return argv


def _check_platform():
    """A JAX_PLATFORMS this machine cannot serve (`cuda` without a GPU) fails here in one
    line, instead of a 46-line bare AssertionError when the first job starts JAX."""
    wanted = os.environ.get("JAX_PLATFORMS", "")
    if not wanted or wanted == "cpu":
        return
    import jax

    try:
        jax.devices()
    except Exception as e:  # jax raises RuntimeError or AssertionError by backend
        text = str(e).strip().splitlines()
        _fail(
            f"JAX_PLATFORMS={wanted}: no such backend on this machine "
            f"({type(e).__name__}{': ' + text[0] if text else ''}); unset it or use "
            f"JAX_PLATFORMS=cpu"
        )


def _stop_on_interrupt():
    """Ctrl-C (SIGINT, also SIGTERM) stops the process at once with one line and exit
    code 130 (143), whatever it is doing (compiling, running a chunk, writing). Python
    runs signal handlers only in the main thread between bytecodes, not while it waits
    on XLA; so the signal's wakeup byte (`signal.set_wakeup_fd`) wakes a helper thread,
    which removes what this process was writing in the folders it holds (temporaries,
    and the files of a result without its summary.json: never complete) and exits
    without the interpreter's teardown (which crashed with SIGSEGV during a compile).
    Finished results stay: each is complete. The stop happens even where the line
    cannot be written (stderr a closed pipe). Child processes keep default handlers."""
    import select
    import signal
    import threading

    r, w = os.pipe()
    os.set_blocking(w, False)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: None)  # the helper thread acts; main goes on meanwhile
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)

    def wait():
        select.select([r], [], [])
        got = os.read(r, 1)[:1]
        sigint = not got or got[0] == signal.SIGINT
        try:  # from here on the process stops, whatever fails on the way
            try:
                from nats_jax import store

                for folder in list(store._HELD):
                    store.remove_stale_temporaries(folder)
                    if not os.path.exists(os.path.join(folder, store.SUMMARY)):
                        store.discard_result(folder)
            except Exception:
                pass  # what stays is incomplete (no summary.json): never taken for a result
            try:
                sys.stdout.flush()
            except Exception:
                pass
            name = "interrupted (Ctrl-C)" if sigint else "terminated (SIGTERM)"
            try:
                os.write(2, f"nats-sim: {name}: stopped; finished results are kept\n".encode())
            except OSError:
                pass  # stderr a closed pipe (`nats-sim ... 2>&1 | head`): a stop without its line
        finally:
            os._exit(130 if sigint else 143)

    threading.Thread(target=wait, name="nats-sim-interrupt", daemon=True).start()


GRAMMAR = "https://hydra.cc/docs/advanced/override_grammar/basic/"


def grammar_error(override: str) -> str | None:
    """Why Hydra's override grammar cannot read `override` (`k=[1,2`), in one line
    naming it, or None where it parses (Hydra's own report: three lines, exit 1)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        OverridesParser.create().parse_override(override)
    except HydraException as e:
        why = " ".join(str(e).split())  # the grammar's own words ("missing EQUAL at '<EOF>'")
        return f"invalid override {override!r}: {why} (the override grammar: {GRAMMAR})"
    return None


def _check_grammar(argv: list[str]):
    """Each override Hydra's grammar cannot read fails here in one line, exit 2. The
    overrides are the arguments Hydra's own parser leaves after its flags."""
    import argparse

    from hydra._internal.utils import get_args_parser

    if "--version" in argv:  # an action that prints and exits: Hydra's
        return
    parser = get_args_parser()
    parser.exit_on_error = False
    try:
        overrides = parser.parse_known_args(argv)[0].overrides
    except argparse.ArgumentError:
        return  # a bad flag: Hydra reports it
    for arg in overrides:
        why = grammar_error(arg)
        if why is not None:
            _fail(why)


ROOM = (errno.EFBIG, errno.ENOSPC, errno.EDQUOT)  # a file-size limit, a full disk, a quota


def write_error(e: OSError) -> str:
    """Why a write failed for want of room, in one line, with the file-size limit
    (`ulimit -f`) where that was it."""
    why = f"[Errno {e.errno}] {e.strerror}"
    if e.errno == errno.EFBIG:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if soft != resource.RLIM_INFINITY:
            why += f" (the file-size limit, ulimit -f, is {soft} bytes)"
    return why


def _file_written(e: BaseException) -> str | None:
    """The name of the open file held by the innermost frame of e's traceback that
    holds one (a write to an open file raises without the file's name), or None."""
    name, tb = None, e.__traceback__
    while tb is not None:
        for v in tb.tb_frame.f_locals.values():
            if isinstance(getattr(v, "name", None), str) and callable(getattr(v, "write", None)):
                name = v.name
        tb = tb.tb_next
    return name


def _one_line_write_errors():
    """A file Hydra writes (.hydra/*.yaml, multirun.yaml) that does not fit (a file-size
    limit, a full disk, a quota) fails with one line and exit 2; Hydra's
    `run_and_report`, which wraps the whole run, would print a traceback and exit 1.
    Hydra has no hook there (it catches every exception of the run), so its
    `run_and_report` is wrapped; where a Hydra version has none, its report stays. The
    app's own writes report theirs where they happen (`_compute`)."""
    from hydra._internal import utils as hydra_utils

    report = getattr(hydra_utils, "run_and_report", None)
    if report is None or getattr(report, "_nats_one_line", False):
        return

    def run_and_report(func):
        def guarded():
            try:
                return func()
            except OSError as e:
                if e.errno not in ROOM:
                    raise
                name = e.filename or _file_written(e)
                what = f"cannot write {name}" if name else "cannot write a file of the run"
                _fail(f"{what}: {write_error(e)}; stopped, finished results are kept")

        return report(guarded)

    run_and_report._nats_one_line = True
    hydra_utils.run_and_report = run_and_report


def cli():
    _stop_on_interrupt()
    _check_grammar(sys.argv[1:])
    nats_jax.use_host_devices()  # before JAX starts (import nats_jax leaves XLA_FLAGS alone)
    _check_choices(sys.argv[1:])
    sys.argv[1:] = _experiment_sweeper(_policy_overrides(sys.argv[1:]))
    _check_keys(sys.argv[1:])
    _check_choices([a for a in sys.argv[1:] if a.startswith("hydra/sweeper=")])
    _check_platform()
    _check_output_dir(sys.argv[1:])
    nats_local.register()
    _one_line_write_errors()
    main()
