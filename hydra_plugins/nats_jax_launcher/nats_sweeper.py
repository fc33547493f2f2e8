"""`hydra/sweeper=nats_basic`: the default sweeper of nats_jax multiruns.

Hydra's basic sweeper (same sweep syntax, same `hydra.sweeper.params`, same batches),
except that its check that every cell of a batch composes before the batch is launched
goes through `compose.Composer`: one Hydra composition per structure of the sweep
instead of one per cell, shared with the local launcher (which then composes nothing).
"""

import time
from collections.abc import Sequence
from dataclasses import dataclass

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.config_store import ConfigStore

from hydra_plugins.nats_jax_launcher import compose
from hydra_plugins.nats_jax_launcher.timing import STUDY, timed


@dataclass
class NatsBasicSweeperConf:
    _target_: str = "hydra_plugins.nats_jax_launcher.nats_sweeper.NatsBasicSweeper"
    max_batch_size: int | None = None
    params: dict[str, str] | None = None


ConfigStore.instance().store(
    group="hydra/sweeper", name="nats_basic", node=NatsBasicSweeperConf, provider="nats_jax"
)


class NatsBasicSweeper(BasicSweeper):
    def __init__(self, max_batch_size: int | None = None, params: dict | None = None) -> None:
        # BasicSweeper.__init__ calls super(BasicSweeper, self), and Hydra's plugin scan
        # loads its module a second time: that name is then another class than our base.
        self.overrides = None
        self.batch_index = 0
        self.max_batch_size = max_batch_size
        self.params = params or {}
        self.hydra_context = self.config = self.launcher = None

    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        assert self.hydra_context is not None and self.config is not None
        STUDY.setdefault("first", time.perf_counter())
        with timed("compose"):
            compose.composer(self.hydra_context.config_loader, self.config).keep(batch)
