"""`hydra/launcher=nats_local`: the default launcher of nats_jax multiruns.

Hydra finds it by scanning the `hydra_plugins` namespace; an editable install hides the
namespace from that scan, so the app also registers it explicitly (`register()`).

Runs every job in this process, like Hydra's basic launcher, but simulates the
pending cells that share a compiled program together (see nats_jax.batch): one
compile per program shape and one vmapped run per group. Right after a group, each of
its jobs writes its own results from the batch and reports `cell i/N`. Set
`hydra.launcher.batch=false` to run cells one by one (programs are still reused across
cells of one shape).

Before any work every cell's config is validated; one bad cell refuses the whole sweep
with one line naming every bad cell (exit code 2, nothing computed or written). A group
computes only the cells whose folder lock it gets: a second process on the same sweep
folder leaves them to the first and waits for their results in their jobs.
"""

import logging
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import (
    JobReturn,
    JobRuntime,
    JobStatus,
    _flush_loggers,
    configure_log,
    env_override,
    filter_overrides,
    setup_globals,
)
from hydra.plugins.launcher import Launcher
from omegaconf import OmegaConf, open_dict, read_write

from hydra_plugins.nats_jax_launcher import (
    compose,
    nats_sweeper,  # noqa: F401  (stores its config)
)
from hydra_plugins.nats_jax_launcher.timing import STUDY, timed

log = logging.getLogger(__name__)


@dataclass
class NatsLocalLauncherConf:
    _target_: str = "hydra_plugins.nats_jax_launcher.nats_local.NatsLocalLauncher"
    batch: bool = True
    compile_workers: int | None = None  # threads compiling programs; null: one per core
    # Where the groups run (`dispatch`): local (this process), ray (one Ray task per
    # group or slice) or submitit (one submitit job per group or slice: SLURM, or the
    # local executor). group_size: at most this many cells per task or job (null: a
    # whole group).
    dispatch: str = "local"
    group_size: int | None = None
    ray_address: str | None = None  # ray.init(address=...): null a new local cluster
    ray_init: dict[str, Any] = field(default_factory=dict)  # more ray.init arguments
    submitit_folder: str = "${hydra.sweep.dir}/.submitit/%j"
    submitit_cluster: str | None = None  # submitit.AutoExecutor's: null auto, slurm, local
    submitit_params: dict[str, Any] = field(default_factory=dict)  # update_parameters(...)


ConfigStore.instance().store(
    group="hydra/launcher", name="nats_local", node=NatsLocalLauncherConf, provider="nats_jax"
)


DISPATCH = ("local", "ray", "submitit")


class NatsLocalLauncher(Launcher):
    def __init__(
        self,
        batch: bool = True,
        compile_workers: int | None = None,
        dispatch: str = "local",
        group_size: int | None = None,
        ray_address: str | None = None,
        ray_init: dict | None = None,
        submitit_folder: str = ".submitit/%j",
        submitit_cluster: str | None = None,
        submitit_params: dict | None = None,
    ) -> None:
        if dispatch not in DISPATCH:
            print(
                f"nats-sim: error: invalid config: hydra.launcher.dispatch={dispatch}; "
                f"allowed: {' | '.join(DISPATCH)}",
                file=sys.stderr,
            )
            sys.exit(2)
        if group_size is not None and (not isinstance(group_size, int) or group_size < 1):
            print(
                f"nats-sim: error: invalid config: hydra.launcher.group_size={group_size}; "
                "allowed: null or an integer >= 1",
                file=sys.stderr,
            )
            sys.exit(2)
        self.batch = batch
        self.compile_workers = compile_workers or os.cpu_count() or 1
        self.dispatch, self.group_size = dispatch, group_size
        self.ray_address, self.ray_init = ray_address, dict(ray_init or {})
        self.submitit_folder, self.submitit_cluster = submitit_folder, submitit_cluster
        self.submitit_params = dict(submitit_params or {})
        self.config = self.task_function = self.hydra_context = None

    def setup(self, *, hydra_context, task_function, config) -> None:
        self.config, self.task_function, self.hydra_context = config, task_function, hydra_context

    def _job_configs(self, job_overrides, initial_job_idx):
        c = compose.composer(self.hydra_context.config_loader, self.config)
        out = []
        for idx, overrides in enumerate(job_overrides, start=initial_job_idx):
            cfg = c.take(overrides)
            with open_dict(cfg):
                cfg.hydra.job.id = idx
                cfg.hydra.job.num = idx
            out.append(cfg)
        return out

    def _tasks(self, configs) -> list[tuple[str, dict]]:
        """(job folder, task config) of each job."""
        out = []
        hc = HydraConfig.instance()
        saved = hc.cfg
        try:
            for cfg in configs:
                # The `${hydra:...}` resolver reads HydraConfig's config: this cell's, for
                # the job folder (set_config would copy its Hydra node first).
                hc.cfg = cfg
                out_dir = os.path.join(
                    str(OmegaConf.select(cfg, "hydra.sweep.dir")),
                    str(OmegaConf.select(cfg, "hydra.sweep.subdir")),
                )
                out.append((out_dir, _task_container(cfg)))
        finally:
            hc.cfg = saved
        return out

    @staticmethod
    def _validate(tasks, job_overrides):
        """Exits (code 2) with one line naming every invalid cell, before any work."""
        import jax

        from nats_jax import batch, store
        from nats_jax import config as config_mod

        bad = []
        for i, ((out, task), overrides) in enumerate(zip(tasks, job_overrides)):
            jax.config.update("jax_enable_x64", task.get("precision") == "float64")
            try:
                batch.build(task)
                why = store.unwritable(out)
                if why is not None:
                    why = f"cannot write to its folder: {why}"
                elif task.get("resume", True):
                    why = store.other_result(out, task)
                    why = None if why is None else f"its folder {why}"
            except config_mod.ConfigError as e:
                why = str(e)
            if why is not None:
                bad.append((i, " ".join(filter_overrides(overrides)), why))
        if bad:
            print(
                f"nats-sim: error: {len(bad)} of {len(tasks)} cells invalid, sweep not run: "
                + collapse(bad),
                file=sys.stderr,
            )
            sys.exit(2)

    def _run(self, i, n, initial_job_idx, overrides, cfg) -> JobReturn:
        cell = " ".join(filter_overrides(overrides))
        log.info(f"cell {i + 1}/{n} #{initial_job_idx + i}: {cell}")
        ret = run_job(self.hydra_context, self.task_function, cfg)
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        return ret

    def _compile_ahead(self, groups, configs) -> dict:
        """Futures of the groups' compiles (group index -> seconds) on compile_workers
        threads, submitted in run order: XLA compiles outside the GIL, so programs
        compile side by side and the next groups' while the current one runs. Only where
        all groups share a precision (jax_enable_x64 is one setting per process) and
        there is more than one group; else {} (each group compiles when it runs)."""
        if self.compile_workers < 2 or len(groups) < 2 or len({g.precision for g in groups}) > 1:
            return {}
        import jax

        from nats_jax import batch

        jax.config.update("jax_enable_x64", groups[0].precision == "float64")
        pool = ThreadPoolExecutor(self.compile_workers, thread_name_prefix="nats-compile")
        futures = {
            g: pool.submit(batch.compile_group, group, configs[g]) for g, group in enumerate(groups)
        }
        pool.shutdown(wait=False)  # its threads end when the queue is done
        return futures

    def _batched(self, tasks, run) -> dict[int, JobReturn]:
        """Runs the pending cells group by group, each group's jobs right after it."""
        from nats_jax import batch, store

        with timed("check"):
            pending = [
                i
                for i, (out, task) in enumerate(tasks)
                if not (task["resume"] and store.complete_result(out, task) is not None)
            ]
            groups = batch.plan([tasks[i][1] for i in pending])
        runs, cells, compile_s, run_s = {}, 0, 0.0, 0.0
        STUDY["cells"] += len(tasks)
        compiling = self._compile_ahead(
            groups, [[tasks[pending[m]][1] for m in g.members] for g in groups]
        )
        for g, group in enumerate(groups):
            members = [pending[m] for m in group.members]
            t0 = time.perf_counter()
            compiled_s = compiling[g].result() if g in compiling else 0.0
            STUDY["compile"] += time.perf_counter() - t0  # waiting for it
            STUDY["compile_threads"] += compiled_s
            stats = run_unit(
                group, {i: tasks[i] for i in members}, run,
                f"batch {g + 1}/{len(groups)}", compiled_s,
            )  # fmt: skip
            runs.update(stats.pop("runs"))
            cells, compile_s, run_s = (
                cells + stats["cells"],
                compile_s + stats["compile_s"],
                run_s + stats["run_s"],
            )
            STUDY["compile"] += stats["compile_s"] - compiled_s  # compiled here
            STUDY["run"] += stats["run_s"]
        if groups:
            log.info(
                f"{cells} cells in {len(groups)} programs: compile {compile_s:.1f} s"
                + (f" (summed over {self.compile_workers} threads)" if compiling else "")
                + f", run {run_s:.1f} s"
            )
        return runs

    def launch(
        self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int
    ) -> Sequence[JobReturn]:
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        with timed("compose"):
            configs = self._job_configs(job_overrides, initial_job_idx)
            tasks = self._tasks(configs)
        with timed("check"):
            self._validate(tasks, job_overrides)
        n = len(configs)
        log.info(f"Launching {n} jobs locally" + (" (batched)" if self.batch else ""))

        def run(i):
            return self._run(i, n, initial_job_idx, job_overrides[i], configs[i])

        from nats_jax import batch

        try:
            if self.dispatch != "local":
                runs = self._dispatched(tasks, configs, job_overrides, initial_job_idx)
            else:
                runs = self._batched(tasks, run) if self.batch else {}
            with timed("jobs"):
                return [runs[i] if i in runs else run(i) for i in range(n)]
        finally:
            batch.forget_runs()

    def _units(self, tasks) -> list[tuple]:
        """(group, indices of its pending cells) of every task or job to dispatch: the
        batched launcher's groups, each cut into slices of at most group_size cells."""
        from nats_jax import batch, store

        pending = [
            i
            for i, (out, task) in enumerate(tasks)
            if not (task["resume"] and store.complete_result(out, task) is not None)
        ]
        units = []
        for group in batch.plan([tasks[i][1] for i in pending]):
            members = [pending[m] for m in group.members]
            size = self.group_size or len(members)
            units += [(group, members[k : k + size]) for k in range(0, len(members), size)]
        return units

    def _dispatched(self, tasks, configs, job_overrides, initial_job_idx) -> dict:
        """Runs each unit (`_units`) as one Ray task or one submitit job: in its own
        process it runs the unit's program and then its cells' jobs (`remote_unit`:
        the same locks, resume and files as here); returns their JobReturns."""
        from hydra.core.singleton import Singleton

        units = self._units(tasks)
        STUDY["cells"] += len(tasks)
        state = Singleton.get_state()
        n = len(configs)
        payloads = [
            dict(
                singletons=state,
                hydra_context=self.hydra_context,
                task_function=self.task_function,
                hydra_logging=self.config.hydra.hydra_logging,
                verbose=self.config.hydra.verbose,
                group=group,
                cells={
                    i: (tasks[i], configs[i], job_overrides[i], initial_job_idx) for i in members
                },
                n=n,
                desc=f"unit {u + 1}/{len(units)}",
            )
            for u, (group, members) in enumerate(units)
        ]
        log.info(
            f"{sum(len(m) for _, m in units)} pending cells in {len(units)} units: "
            f"{len(units)} {'Ray tasks' if self.dispatch == 'ray' else 'submitit jobs'}"
        )
        if not payloads:
            return {}
        if self.dispatch == "ray":
            import ray

            if not ray.is_initialized():
                ray.init(address=self.ray_address, **self.ray_init)
            fn = ray.remote(remote_unit)
            results = ray.get([fn.remote(p) for p in payloads])
        else:
            import submitit

            executor = submitit.AutoExecutor(
                folder=self.submitit_folder, cluster=self.submitit_cluster
            )
            executor.update_parameters(**self.submitit_params)
            jobs = [executor.submit(remote_unit, p) for p in payloads]
            results = [job.result() for job in jobs]
        runs = {}
        for r in results:
            runs.update(r)
        return runs


def run_unit(group, cells: dict, run, desc: str, compiled_s: float = 0.0) -> dict:
    """Runs one group (or a slice of it) and then its cells' jobs, in this process.
    cells: job index -> (job folder, task config); run(i) runs job i. Cells another
    process holds are left to it (their jobs wait for them); one finished meanwhile is
    not computed again; each lock is released right after its job. Returns {"runs":
    job index -> JobReturn, "cells", "compile_s", "run_s"}."""
    from nats_jax import batch, store
    from nats_jax.policies import PolicyError

    mine = [i for i in cells if store.lock(cells[i][0], wait=False)]
    todo = [
        i
        for i in mine
        if not (cells[i][1]["resume"] and store.complete_result(*cells[i]) is not None)
    ]
    out = {"runs": {}, "cells": len(todo), "compile_s": compiled_s, "run_s": 0.0}
    try:
        if todo:
            try:
                stats = batch.run_group(
                    group,
                    [cells[i][1] for i in todo],
                    f"{desc}: {len(todo)} cells of {group.spec.policy}",
                    log=log.info,
                    compiled_s=compiled_s,
                )
            except PolicyError as e:  # users' code (nats_jax.checks): one line
                cells_ = ", ".join(f"#{i}" for i in todo)
                print(
                    f"nats-sim: error: cells {cells_}: run refused, not written: {e}",
                    file=sys.stderr,
                )
                sys.exit(2)
            out.update(compile_s=stats["compile_s"], run_s=stats["run_s"])
        for i in cells:
            with timed("jobs"):
                out["runs"][i] = run(i)
            if i in mine:  # released job by job, in job order: two processes
                mine.remove(i)  # that each wait for a cell the other holds
                store.unlock(cells[i][0])  # would wait forever otherwise
    finally:
        batch.forget()
        for i in mine:
            store.unlock(cells[i][0])
    return out


def remote_unit(payload: dict) -> dict:
    """A dispatched unit in a Ray worker or submitit job: Hydra's globals as in the
    launching process, then `run_unit` with the launcher's job runner; returns job index
    -> JobReturn."""
    from hydra.core.singleton import Singleton

    import nats_jax

    nats_jax.use_host_devices()
    Singleton.set_state(payload["singletons"])
    setup_globals()
    hydra_context, task_function = payload["hydra_context"], payload["task_function"]
    cells, n = payload["cells"], payload["n"]

    def run(i):
        (_, _), cfg, overrides, initial_job_idx = cells[i]
        log.info(
            f"cell {i + 1}/{n} #{initial_job_idx + i}: {' '.join(filter_overrides(overrides))}"
        )
        ret = run_job(hydra_context, task_function, cfg)
        configure_log(payload["hydra_logging"], payload["verbose"])
        return ret

    configure_log(payload["hydra_logging"], payload["verbose"])
    group = payload["group"]
    import jax

    jax.config.update("jax_enable_x64", group.precision == "float64")
    tasks = {i: cells[i][0] for i in cells}
    out = run_unit(group, tasks, run, payload["desc"])
    return out["runs"]


def _task_container(cfg) -> dict:
    """The task part of a cell's config (all but `hydra`) as a resolved dict, copying
    nothing else: each node is resolved in place, against the whole config."""
    out = {}
    for key in cfg:
        if key != "hydra":
            v = cfg[key]
            out[key] = OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v
    return out


def _yaml(node) -> str:
    """`OmegaConf.to_yaml(node)`, the same text, written by libyaml's emitter where PyYAML
    has it (a third of the time; OmegaConf's own representers either way)."""
    if isinstance(node, dict):  # {key: node}: a masked copy's text, without the copy
        container = {k: OmegaConf.to_container(v, resolve=False, enum_to_str=True)
                     for k, v in node.items()}  # fmt: skip
    else:
        container = OmegaConf.to_container(node, resolve=False, enum_to_str=True)
    return yaml.dump(
        container, default_flow_style=False, allow_unicode=True, sort_keys=False, Dumper=_DUMPER
    )


def _dumper():
    from omegaconf._utils import OmegaConfDumper

    base = getattr(yaml, "CDumper", None) or yaml.Dumper

    class Dumper(base):
        pass

    Dumper.add_representer(str, OmegaConfDumper.str_representer)
    return Dumper


_DUMPER = _dumper()


def run_job(hydra_context, task_function, config) -> JobReturn:
    """Hydra's `hydra.core.utils.run_job` for a sweep job (job folder hydra.sweep.dir /
    hydra.sweep.subdir), with no copy of the config's Hydra node where Hydra makes three
    and one of its task part where Hydra makes two full copies: the same folder, .hydra
    files, job logging, callbacks, working folder and JobReturn. `config` is the cell's
    own (composed for it, used by nothing else): it gets its runtime.output_dir, its
    Hydra node is made read-only and serves as `HydraConfig` during the job (Hydra's
    `set_config` would copy it first), and it is the JobReturn's `hydra_cfg` (whose
    `.hydra` is the job's Hydra node, as in Hydra's)."""
    hc = HydraConfig.instance()
    orig_hydra_cfg, old_cwd = hc.cfg, os.getcwd()
    hc.cfg = config  # the job folder may interpolate ${hydra:...}
    output_dir = os.path.join(
        str(OmegaConf.select(config, "hydra.sweep.dir")),
        str(OmegaConf.select(config, "hydra.sweep.subdir")),
    )
    with read_write(config.hydra.runtime), open_dict(config.hydra.runtime):
        config.hydra.runtime.output_dir = os.path.abspath(output_dir)
    OmegaConf.set_readonly(config.hydra, True)
    chdir = False
    try:
        ret = JobReturn()
        task_cfg = OmegaConf.masked_copy(config, [k for k in config if k != "hydra"])
        OmegaConf.set_struct(task_cfg, True)
        ret.cfg = task_cfg
        ret.hydra_cfg = config  # HydraConfig.get() is its .hydra, this job's alone
        ret.overrides = OmegaConf.to_container(config.hydra.overrides.task)
        Path(output_dir).mkdir(parents=True, exist_ok=True)
        chdir = bool(config.hydra.job.chdir)  # version_base 1.3: null means false
        if chdir:
            os.chdir(output_dir)
        ret.working_dir = os.getcwd()
        configure_log(config.hydra.job_logging, config.hydra.verbose)
        if config.hydra.output_subdir is not None:
            folder = Path(config.hydra.runtime.output_dir) / str(config.hydra.output_subdir)
            folder.mkdir(parents=True, exist_ok=True)
            for name, node in (
                ("config.yaml", task_cfg),
                ("hydra.yaml", {"hydra": config.hydra}),
                ("overrides.yaml", config.hydra.overrides.task),
            ):
                (folder / name).write_text(_yaml(node), encoding="utf-8")
        with env_override(ret.hydra_cfg.hydra.job.env_set):
            hydra_context.callbacks.on_job_start(config=config, task_function=task_function)
            try:
                ret.return_value = task_function(task_cfg)
                ret.status = JobStatus.COMPLETED
            except Exception as e:
                ret.return_value = e
                ret.status = JobStatus.FAILED
        ret.task_name = JobRuntime.instance().get("name")
        _flush_loggers()
        hydra_context.callbacks.on_job_end(config=config, job_return=ret)
        return ret
    finally:
        hc.cfg = orig_hydra_cfg
        if chdir:
            os.chdir(old_cwd)


def collapse(bad: list[tuple[int, str, str]], shown: int = 4) -> str:
    """One line for the refused cells (index, overrides, reason): cells refused for the
    same reason share one entry ("196 cells (#0-#195): reason"), and past `shown`
    reasons the rest are counted, so the line stays short however many cells fail."""
    by_reason: dict[str, list] = {}
    for i, cell, why in bad:
        by_reason.setdefault(why, []).append((i, cell))
    parts = []
    for why, cells in list(by_reason.items())[:shown]:
        if len(cells) == 1:
            parts.append(f"#{cells[0][0]} ({cells[0][1]}): {why}")
        else:
            idx = [i for i, _ in cells]
            span = (
                f"#{idx[0]}-#{idx[-1]}"
                if idx == list(range(idx[0], idx[-1] + 1))
                else (", ".join(f"#{i}" for i in idx[:8]) + (", ..." if len(idx) > 8 else ""))
            )
            parts.append(f"{len(cells)} cells ({span}): {why}")
    rest = sum(len(c) for c in list(by_reason.values())[shown:])
    if rest:
        parts.append(f"and {rest} more cells for {len(by_reason) - shown} other reasons")
    return " | ".join(parts)


def register():
    """Makes the launcher known to Hydra even where plugin scanning cannot see it."""
    from hydra.core.plugins import Plugins

    Plugins.instance().register(NatsLocalLauncher)
    Plugins.instance().register(nats_sweeper.NatsBasicSweeper)
