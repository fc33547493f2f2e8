"""`hydra/launcher=nats_local`: the default launcher of nats_jax multiruns.

Hydra finds it by scanning the `hydra_plugins` namespace; an editable install hides the
namespace from that scan, so the app also registers it explicitly (`register()`).

Runs every job in this process, like Hydra's basic launcher, but first simulates all
pending cells that share a compiled program together (see nats_jax.batch): one
compile per program shape and one vmapped run per group. Each job then writes its
own results from the batch, and reports `cell i/N`. Set `hydra.launcher.batch=false`
to run cells one by one (programs are still reused across cells of one shape).
"""


import copy
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from omegaconf import OmegaConf, open_dict, read_write

log = logging.getLogger(__name__)


@dataclass
class NatsLocalLauncherConf:
    _target_: str = "hydra_plugins.nats_jax_launcher.nats_local.NatsLocalLauncher"
    batch: bool = True


ConfigStore.instance().store(group="hydra/launcher", name="nats_local",
                             node=NatsLocalLauncherConf, provider="nats_jax")


class NatsLocalLauncher(Launcher):
    def __init__(self, batch: bool = True) -> None:
        self.batch = batch
        self.config = self.task_function = self.hydra_context = None

    def setup(self, *, hydra_context, task_function, config) -> None:
        self.config, self.task_function, self.hydra_context = config, task_function, hydra_context

    def _job_configs(self, job_overrides, initial_job_idx):
        out = []
        for idx, overrides in enumerate(job_overrides, start=initial_job_idx):
            cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(cfg):
                cfg.hydra.job.id = idx
                cfg.hydra.job.num = idx
            out.append(cfg)
        return out

    def _pending(self, configs) -> list[dict]:
        """Task configs of the jobs without a complete result in their folder."""
        from nats_jax.store import complete_result

        pending = []
        saved = HydraConfig.instance().cfg
        for cfg in configs:
            HydraConfig.instance().set_config(cfg)  # job folder interpolations need it
            out_dir = os.path.join(str(OmegaConf.select(cfg, "hydra.sweep.dir")),
                                   str(OmegaConf.select(cfg, "hydra.sweep.subdir")))
            task_cfg = copy.deepcopy(cfg)
            with read_write(task_cfg), open_dict(task_cfg):
                del task_cfg["hydra"]
            task = OmegaConf.to_container(task_cfg, resolve=True)
            if not (task.get("resume", True) and complete_result(out_dir, task) is not None):
                pending.append(task)
        if saved is not None:
            HydraConfig.instance().set_config(saved)
        return pending

    def launch(self, job_overrides: Sequence[Sequence[str]],
               initial_job_idx: int) -> Sequence[JobReturn]:
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        configs = self._job_configs(job_overrides, initial_job_idx)
        n = len(configs)
        log.info(f"Launching {n} jobs locally" + (" (batched)" if self.batch else ""))
        if self.batch:
            from nats_jax import batch

            pending = self._pending(configs)
            if pending:
                stats = batch.precompute(pending, log=log.info)
                log.info(f"{stats['cells']} cells in {stats['groups']} programs: compile "
                         f"{stats['compile_s']:.1f} s, run {stats['run_s']:.1f} s")
        runs = []
        for i, (overrides, cfg) in enumerate(zip(job_overrides, configs)):
            log.info(f"cell {i + 1}/{n} #{initial_job_idx + i}: {' '.join(filter_overrides(overrides))}")
            runs.append(run_job(hydra_context=self.hydra_context, task_function=self.task_function,
                                config=cfg, job_dir_key="hydra.sweep.dir",
                                job_subdir_key="hydra.sweep.subdir"))
            configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        return runs


def register():
    """Makes the launcher known to Hydra even where plugin scanning cannot see it."""
    from hydra.core.plugins import Plugins

    Plugins.instance().register(NatsLocalLauncher)
