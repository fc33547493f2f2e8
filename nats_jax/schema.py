"""The configuration's keys and defaults, in one place (a structured schema).

`Config` mirrors conf/config.yaml with its `policy` and `noise` groups (the YAML is
what users read and override; tests/test_config.py checks that it composes to exactly
these defaults). `config.build` falls back to these defaults for keys a caller's
mapping lacks, `config.make_params` and `types.Spec` take theirs from here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class PolicyConf:
    name: str = "nats"  # a built-in (conf/policy/) or an importable module with make()


@dataclass(frozen=True)
class GridConf:
    n1: int = 16  # columns (index l)
    n2: int = 16  # rows (index h)
    cell_size: float = 1.0  # metres per cell (travel)
    start_cell: int = 0  # cell every agent stands on at time 0


@dataclass(frozen=True)
class TerrainConf:
    kind: str = "none"  # none | generated | file
    path: str | None = None  # file: .npy (metres) or GeoTIFF
    seed: int = 0  # generated: seeded spectral terrain
    relief_m: float = 21.0  # generated: max - min height
    fine_size: float = 5.0  # metres per fine pixel; cell_size / fine_size an integer
    observer_height: float = 2.0
    visible_fraction: float = 0.5  # a slot is valid if this much of its cell is in sight


@dataclass(frozen=True)
class SimConf:
    mode: str = "async"  # async | sync
    jitter: float = 0.5  # task duration 1 + U(-jitter, jitter), in [0, 1)
    latency: float = 0.0  # others see a measurement this long after it completes
    p_drop: float = 0.0  # probability a measurement never reaches another agent
    sense_time: float = 1.0  # base task duration
    speed: float | None = None  # metres per time unit; None: travel takes no time
    fail_rate: float = 0.0  # agents fail for good at Exponential(fail_rate) times
    fail_times: tuple = ()  # or at configured times, agents 0, 1, ... (None: never)
    J_max: int | None = None  # async: pad the agent axis to J_max slots
    memory_mb: float = 4096  # device memory bound: bigger cells run in chunks


@dataclass(frozen=True)
class NoiseConf:
    model: str = "one_sided"  # one_sided | gaussian
    sigma2: float | None = 0.005  # band-0 variance
    band_scale: tuple | None = (1.0, 4.0, 9.0)  # per-band variance multipliers
    samples: str | None = None  # CSV of (distance, confidence): fitted noise (DESIGN 7)


@dataclass(frozen=True)
class SBLConf:
    a: float = 0.1  # InvGamma(a, b) hyperprior on the prior variances
    b: float = 1.0
    gamma0: float = 1.0e8  # EM starts from gamma = gamma0
    em_iters: int = 30
    binarize: bool = True  # post-process Thompson samples to {0, mu_s}


@dataclass(frozen=True)
class RewardConf:
    alpha: float = 0.0  # travel weight; 0 = no travel term
    radius: float | None = None  # NATS candidates within this many metres (None: all)


@dataclass(frozen=True)
class AggregateConf:
    kind: str = "curves"  # curves | agents | sparsity | travel | budget | noise
    threshold: float = 0.7
    title: str = ""


@dataclass(frozen=True)
class Config:
    k: int = 5  # number of targets (0 <= k <= M)
    J: int = 4  # agents
    T: int = 128  # measurements per trial, all agents together (T >= J)
    trials: int = 40  # trial i uses fold_in(PRNGKey(seed), i)
    seed: int = 0
    mu_s: float = 1.0  # target signal
    precision: str = "float32"  # float32 | float64
    estimate: str = "policy"  # scored support: policy (DESIGN 8) | llr (nats_jax.llr)
    policy: PolicyConf = field(default_factory=PolicyConf)
    grid: GridConf = field(default_factory=GridConf)
    terrain: TerrainConf = field(default_factory=TerrainConf)
    sim: SimConf = field(default_factory=SimConf)
    noise: NoiseConf = field(default_factory=NoiseConf)
    sbl: SBLConf = field(default_factory=SBLConf)
    reward: RewardConf = field(default_factory=RewardConf)
    report_T: tuple | None = None  # recovery reported at these T; None: T/4 ... T
    thresholds: tuple = (0.5, 0.7)  # time to mean full recovery > threshold
    progress: bool = True  # progress bar on runs longer than about 2 s
    render: bool = False  # also write episode.gif / .png of trial 0
    resume: bool = True  # skip a run whose folder holds a complete result
    aggregate: AggregateConf = field(default_factory=AggregateConf)


DEFAULTS = Config()


def _field(dotted: str) -> tuple[dataclasses.Field, Any]:
    """(field, default) of a dotted key (`"grid.n1"` -> its field, 16); KeyError for an
    unknown key."""
    node: Any = DEFAULTS
    found = None
    for part in dotted.split("."):
        fields = (
            {f.name: f for f in dataclasses.fields(node)} if dataclasses.is_dataclass(node) else {}
        )
        if part not in fields:
            raise KeyError(dotted)
        found, node = fields[part], getattr(node, part)
    return found, node


def default(dotted: str) -> Any:
    """The default of a dotted key (`"grid.n1"` -> 16)."""
    return _field(dotted)[1]


def number_type(dotted: str) -> type:
    """int or float: the type of a numeric key (validation checks values against it)."""
    return int if str(_field(dotted)[0].type).startswith("int") else float


def as_dict() -> dict:
    """The defaults as plain nested dicts and lists (as a composed config holds them)."""

    def plain(x):
        return list(x) if isinstance(x, tuple) else x

    return dataclasses.asdict(DEFAULTS, dict_factory=lambda kv: {k: plain(v) for k, v in kv})
