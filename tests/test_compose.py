"""Sweep cells' configs derived from one composed base per structure (compose.Composer)
against Hydra's own composition of each cell: equal node for node, Hydra node included,
for cells of every shipped experiment and for the kinds of override their commands use."""

import glob
import os

import pytest
from hydra._internal.config_loader_impl import ConfigLoaderImpl
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra._internal.utils import create_config_search_path
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import setup_globals
from hydra.types import RunMode
from omegaconf import OmegaConf, open_dict

from hydra_plugins.nats_jax_launcher import nats_local
from hydra_plugins.nats_jax_launcher.compose import Composer
from nats_jax import app

nats_local.register()  # our launcher and sweeper configs, as the app registers them
setup_globals()  # the ${hydra:...} and ${now:...} resolvers

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERIMENTS = sorted(
    name
    for name in (
        os.path.basename(p)[:-5]
        for p in glob.glob(os.path.join(ROOT, "conf", "experiment", "*.yaml"))
        if not os.path.basename(p).startswith("_")
    )
    # the basic sweeper's grids; an experiment with its own sweeper (tune_travel:
    # Optuna's proposals, composed by that sweeper) has no grid of cells
    if app._experiment_sweeper([f"experiment={name}"]) == [f"experiment={name}"]
)


def _sweep(args: list[str]):
    """(loader, master config, every cell's overrides) as `nats-sim -m ARGS` makes them."""
    loader = ConfigLoaderImpl(config_search_path=create_config_search_path("pkg://nats_jax.conf"))
    master = loader.load_configuration("config", args, run_mode=RunMode.MULTIRUN)
    # As the sweeper does before any cell (it writes multirun.yaml there): the sweep
    # folder resolved, so ${now:...} is cached in the master and every cell copies it.
    str(master.hydra.sweep.dir)
    task = [a for a in args if not a.startswith("hydra")]
    params = [f"{k}={v}" for k, v in (master.hydra.sweeper.params or {}).items()] + task
    parser = OverridesParser.create(config_loader=loader)
    batches = BasicSweeper.split_arguments(parser.parse_overrides(params), None)
    return loader, master, [list(cell) for batch in batches for cell in batch]


def _same(derived, composed, where):
    assert OmegaConf.to_yaml(derived) == OmegaConf.to_yaml(composed), where
    resolved = []
    for cfg in (derived, composed):  # the job folder resolves alike (${hydra:...}, ${now:})
        with open_dict(cfg):  # as the launcher sets them
            cfg.hydra.job.id = cfg.hydra.job.num = 3
        HydraConfig.instance().set_config(cfg)
        task = {k: v for k, v in cfg.items() if k != "hydra"}
        resolved.append(
            (
                OmegaConf.select(cfg, "hydra.sweep.dir"),
                OmegaConf.select(cfg, "hydra.sweep.subdir"),
                OmegaConf.to_container(OmegaConf.create(task), resolve=True),
            )
        )
    assert resolved[0] == resolved[1], where


def _cells(cells, n=4):
    """First, last and evenly spread cells (every structure of these sweeps appears)."""
    if len(cells) <= n:
        return cells
    step = (len(cells) - 1) / (n - 1)
    return [cells[round(i * step)] for i in range(n)]


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_derived_equals_hydra_for_shipped_experiments(experiment):
    loader, master, cells = _sweep([f"experiment={experiment}", "progress=false"])
    c = Composer(loader, master)
    for cell in cells:  # all cells derived: one Hydra composition per structure
        c(cell)
    structures = {
        tuple(o for o in cell if o.split("=")[0] in ("policy", "sensing", "team")) for cell in cells
    }
    assert c.hydra_compositions == len(structures)
    for cell in _cells(cells):
        _same(c(cell), loader.load_sweep_config(master, cell), f"{experiment}: {cell}")


@pytest.mark.parametrize(
    "args",
    [
        # value sweeps of nested keys, ints, floats, strings, null, lists, a group choice,
        # an external policy name (policy.name=...), interpolation-free quoting
        ["noise.sigma2=0.005,0.0100", "k=1,5", "trials=8", "reward.radius=null,2.5"],
        ["policy=nats,rnd", "noise.band_scale=[1,4,9],[1,2,3]", "sim.fail_times=[]"],
        ["policy.name=nats,rnd", "estimate=policy,llr", "noise=fitted", "sim.J_max=8"],
        ["experiment=paper_k1", "policy=nats", "hydra.sweep.dir=/tmp/x", "report_T=[8,16]"],
        ["+extra=1,2", "k=3"],  # an added key: composed by Hydra whole
    ],
)
def test_derived_equals_hydra_for_override_kinds(args):
    loader, master, cells = _sweep(args)
    c = Composer(loader, master)
    for cell in cells:
        _same(c(cell), loader.load_sweep_config(master, cell), str(cell))


def test_a_bad_value_override_fails_as_in_hydra():
    loader, master, cells = _sweep(["noise.sigm2=1,2"])
    with pytest.raises(Exception) as hydra_err:
        loader.load_sweep_config(master, cells[0])
    with pytest.raises(type(hydra_err.value)):
        Composer(loader, master)(cells[0])


SMALL = ["grid.n1=6", "grid.n2=6", "T=24", "trials=2", "report_T=[24]", "progress=false"]


def _structures(cells):
    """The first and last cell of each structure (policy, team, sensing) of a sweep: every
    policy with the first and the last values of the other swept keys."""
    by = {}
    for cell in cells:
        by.setdefault(tuple(o for o in cell if o.split("=")[0] in ("policy", "sensing", "team")),
                      []).append(cell)  # fmt: skip
    return [c for group in by.values() for c in {id(x): x for x in (group[0], group[-1])}.values()]


@pytest.mark.parametrize("experiment", [*EXPERIMENTS, "tune_travel"])
def test_shipped_experiments_cells_validate(experiment):
    """Every structure of every shipped experiment (at a small size) passes `config.build`:
    no setting that a cell's policy does not read (such a setting is refused),
    so the sweeps run as shipped. tune_travel (Optuna's proposals): its base config."""
    from nats_jax import config

    args = [f"experiment={experiment}", *SMALL]
    if experiment == "tune_travel":
        loader = ConfigLoaderImpl(create_config_search_path("pkg://nats_jax.conf"))
        args = app._experiment_sweeper(args)  # its own sweeper (Optuna)
        cfg = loader.load_configuration("config", args, run_mode=RunMode.RUN)
        config.build({k: v for k, v in cfg.items() if k != "hydra"})
        return
    loader, master, cells = _sweep(args)
    c = Composer(loader, master)
    for cell in _structures(cells):
        cfg = c(cell)
        config.build({k: v for k, v in cfg.items() if k != "hydra"})
