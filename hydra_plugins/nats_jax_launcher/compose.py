"""Sweep cells' configs composed once per structure, not once per cell.

Hydra composes a job's config from scratch (defaults list, every config file, then the
overrides): about 0.2 s a cell, paid by the sweeper's batch check and by the launcher
alike. Cells of a sweep differ mostly by plain value overrides (`noise.sigma2=0.01`),
which Hydra applies, in order, to the composed config after composing it
(`ConfigLoaderImpl._load_configuration_impl`). So `Composer` composes, through Hydra,
one base per *structure* (the cell's overrides that pick config-group options, such as
`policy=rnd`, or that add or delete keys) and derives each cell from its base by
Hydra's own override step, then sets the two fields of the Hydra node that name the
cell's overrides (`hydra.overrides.task`, `hydra.job.override_dirname`) as Hydra does.
A cell with any override other than a plain change of a config key (`+key=`, `++key=`,
`~key`, `key=[...]` extensions) is composed by Hydra whole. tests/test_compose.py checks
the derived configs against Hydra's for the cells of every shipped experiment.
"""

from __future__ import annotations

import pickle

from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override, OverrideType
from omegaconf import DictConfig, OmegaConf, open_dict, read_write


class Composer:
    """cfg = Composer(config_loader, master_config)(cell_overrides): the DictConfig that
    `config_loader.load_sweep_config(master_config, cell_overrides)` returns, with one
    Hydra composition per structure (see the module doc)."""

    def __init__(self, config_loader, master_config: DictConfig):
        self.loader, self.master = config_loader, master_config
        self.parser = OverridesParser.create()
        self.bases: dict[tuple[str, ...], bytes] = {}  # pickled
        self.hydra_compositions = 0  # how many times Hydra composed (for tests and --study)
        self.made: dict[tuple[str, ...], DictConfig] = {}  # by `keep`, for `take`
        self.parsed: dict[str, Override] = {}  # `_parse`'s

    def _is_value(self, o: Override) -> bool:
        """A plain change of a config key, applied after composition (not a group)."""
        return (
            o.type == OverrideType.CHANGE
            and o.package is None
            and not o.is_sweep_override()
            and not o.is_hydra_override()
            and not self.loader.repository.group_exists(o.key_or_group)
        )

    def _hydra(self, overrides: list[str]) -> DictConfig:
        self.hydra_compositions += 1
        return self.loader.load_sweep_config(self.master, overrides)

    def keep(self, batch) -> None:
        """Composes every cell of `batch` (raising Hydra's error on a cell that does not
        compose) and keeps them, the last batch only, for `take`."""
        self.made = {tuple(o): self(list(o)) for o in batch}

    def take(self, overrides) -> DictConfig:
        """The config `keep` made for these overrides (handed out once), else a new one."""
        cfg = self.made.pop(tuple(overrides), None)
        return cfg if cfg is not None else self(list(overrides))

    def _parse(self, overrides: list[str]) -> list[Override]:
        """Hydra's parse of the overrides, each distinct one parsed once per sweep (the
        cells of a sweep share a few; Hydra's parser takes milliseconds per line)."""
        for o in overrides:
            if o not in self.parsed:
                (self.parsed[o],) = self.parser.parse_overrides([o])
        return [self.parsed[o] for o in overrides]

    def __call__(self, overrides: list[str]) -> DictConfig:
        parsed = self._parse(list(overrides))
        if any(o.type != OverrideType.CHANGE for o in parsed):
            return self._hydra(list(overrides))
        structure = tuple(o.input_line for o in parsed if not self._is_value(o))
        if structure not in self.bases:  # kept pickled: a copy is an unpickling (0.8 ms;
            #                                a deepcopy of the config takes 5 ms)
            self.bases[structure] = pickle.dumps(self._hydra(list(structure)))
        cfg = pickle.loads(self.bases[structure])
        OmegaConf.copy_cache(from_config=self.master, to_config=cfg)  # ${now:} etc.
        ConfigLoaderImpl._apply_overrides_to_config([o for o in parsed if self._is_value(o)], cfg)
        node = cfg.hydra
        with read_write(node), open_dict(node):
            node.overrides.task = [o.input_line for o in parsed]
            dirname = node.job.config.override_dirname
            node.job.override_dirname = get_overrides_dirname(
                overrides=parsed,
                kv_sep=dirname.kv_sep,
                item_sep=dirname.item_sep,
                exclude_keys=dirname.exclude_keys,
            )
        return cfg


_LAST: list[Composer] = []  # the composer of the sweep running in this process


def composer(config_loader, master_config: DictConfig) -> Composer:
    """The Composer of this sweep (of this master config): the sweeper's batch check and
    the launcher share its bases; a new sweep gets a new one."""
    if not _LAST or _LAST[0].master is not master_config or _LAST[0].loader is not config_loader:
        _LAST[:] = [Composer(config_loader, master_config)]
    return _LAST[0]
