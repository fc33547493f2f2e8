"""The configuration's keys, defaults and documentation, in one place (a structured schema).

`Config` is the whole configuration. conf/config.yaml (what users read and override)
and conf/noise/bands.yaml are written from it by `python -m nats_jax.schema --write`,
each key with its doc as a comment; tests/test_config.py fails when they differ.
`config.build` falls back to these defaults for keys a caller's mapping lacks,
`config.make_params` and `types.Spec` take theirs from here, and validation reads the
number types. The other group options (conf/policy/, conf/noise/fitted.yaml,
conf/experiment/) are overrides written by hand.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple


class ConfigError(ValueError):
    """Bad configuration value; str() is one line: key, value, what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str):
        super().__init__(f"invalid config: {key}={value!r}; allowed: {allowed}")
        self.key, self.value, self.allowed = key, value, allowed


class Check(NamedTuple):
    """A key's own rule: `ok(value)` for a value of the key's type (null values of a
    nullable key are not checked), and what is allowed (the error's text)."""

    ok: Callable[[Any], bool]
    allowed: str


def one_of(*names: str) -> Check:
    return Check(lambda v: v in names, ", ".join(names))


def above(lo, what="a number") -> Check:
    return Check(lambda v: v > lo, f"{what} > {lo:g}")


def at_least(lo, what="a number") -> Check:
    return Check(lambda v: v >= lo, f"{what} >= {lo:g}")


def between(lo, hi, what="a number", hi_open=False, lo_open=False) -> Check:
    def ok(v):
        return (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)

    return Check(ok, f"{what} in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}")


def each(rule: Callable[[Any], bool], allowed: str, length: int | None = None) -> Check:
    """A list whose every (non-null) element satisfies `rule` (and of `length`)."""

    def ok(v):
        return (length is None or len(v) == length) and all(x is None or rule(x) for x in v)

    return Check(ok, allowed)


class Param(NamedTuple):
    """Where a key's value goes among the traced numbers (`types.Params`): the field, its
    array type, and the conversions `config.make_params`, `config.build` and
    `config.values_of` apply (each None: the value as it is)."""

    field: str  # the Params field
    dtype: str = "float"  # float (the default float dtype) | floats (a 1-d list) | int32 | bool
    to: Callable | None = None  # make_params's argument -> the array's value
    back: Callable | None = None  # the array's value (a NumPy scalar or array) -> the key's
    arg: str | None = None  # make_params's keyword (None: the field's name)
    of: Callable | None = None  # the key's value -> make_params's argument


class SpecField(NamedTuple):
    """Where a key's value goes in the program's structure (`types.Spec`), and back."""

    field: str
    to: Callable | None = None  # the key's value -> the Spec field's
    back: Callable | None = None  # the Spec field's value -> the key's


class Column(NamedTuple):
    """A cell coordinate of the aggregated tables: its column name and its place among
    the columns (`aggregate.CELL_KEYS`, in increasing `at`)."""

    name: str
    at: int


def _inf_none(x):
    return None if math.isinf(float(x)) else float(x)


def none_to(value: float) -> Callable:
    """None -> value (an 'off' that the program reads as +-inf)."""
    return lambda v: value if v is None else v


# The conversions of the keys whose config value is not the traced number itself.
INF_IS_NONE = dict(to=none_to(math.inf), back=_inf_none)  # null = no limit
SPEED = dict(
    to=lambda v: 0.0 if not v else 1.0 / v,  # time per metre; 0: travel takes no time
    back=lambda x: None if float(x) == 0 else 1.0 / float(x),
)
FAIL_TIMES = dict(
    to=lambda v: [math.inf if t is None else t for t in v],
    back=lambda x: tuple(_inf_none(t) for t in x.ravel()),
)


def _noise_model(one_sided) -> str:
    return "one_sided" if one_sided else "gaussian"


def key(
    default,
    doc: str = "",
    check: Check | None = None,
    item: type | None = None,
    *,
    spec: SpecField | str | None = None,
    param: Param | str | None = None,
    column: Column | None = None,
):
    """A config key: its default, its documentation (a line of conf/config.yaml; a doc
    may hold several lines), its own rule `check` (applied by `config.check_keys`, with
    every other key's, in one loop), for a list the type of its elements, and where its
    value goes: the `Spec` field (`spec`) and/or the `Params` field (`param`, a traced
    number) with their conversions, and its `column` as a cell coordinate of the
    aggregated tables. A new traced number is one such entry plus its use."""
    if isinstance(spec, str):
        spec = SpecField(spec)
    if isinstance(param, str):
        param = Param(param)
    meta = {"doc": doc, "check": check, "item": item, "spec": spec, "param": param}
    return field(default=default, metadata={**meta, "column": column})


def group(cls, doc: str = ""):
    """A nested group of keys (a section of conf/config.yaml, with `doc` beside its name)."""
    return field(default_factory=cls, metadata={"doc": doc})


# Upper bounds of the static sizes (each one compiled into the program's shapes or loop
# counts; `config.validate` then estimates the memory and time of what they allow).
MAX_STEPS = 100  # world.max_steps
MAX_EM_ITERS = 1000  # sbl.em_iters
MAX_SIMULATIONS = 10_000  # cast.simulations
MAX_DEPTH = 1000  # cast.depth
MAX_BRANCHES = 1024  # cast.branches


@dataclass(frozen=True)
class PolicyConf:
    name: str = key(
        "nats",
        "a built-in (conf/policy/) or an importable module with make()",
        spec="policy",
        column=Column("policy", 0),
    )


@dataclass(frozen=True)
class GridConf:
    n1: int = key(
        16, "columns (index l)", at_least(1, "an integer"), spec="n1", column=Column("n1", 1)
    )
    n2: int = key(
        16, "rows (index h)", at_least(1, "an integer"), spec="n2", column=Column("n2", 2)
    )
    cell_size: float = key(1.0, "metres per cell (travel)", above(0), spec="cell_size")
    start_cell: int = key(0, "cell every agent stands on at time 0", spec="start_cell")


@dataclass(frozen=True)
class TerrainConf:
    kind: str = key("none", "none | generated | file", one_of("none", "generated", "file"))
    path: str | None = key(None, "file: .npy (metres) or GeoTIFF (extra nats_jax[geotiff])")
    seed: int = key(0, "generated: seeded spectral terrain")
    relief_m: float = key(
        21.0, "generated: max - min height (the paper's field: 21 m)", at_least(0)
    )
    fine_size: float = key(5.0, "metres per fine pixel; grid.cell_size / fine_size an integer")
    observer_height: float = key(2.0, "metres above the ground at the agent's cell", at_least(0))
    visible_fraction: float = key(
        0.5,
        "a slot is valid if at least this much of its cell is in sight",
        between(0, 1, lo_open=True),
    )


@dataclass(frozen=True)
class SimConf:
    mode: str = key(
        "async", "async | sync", one_of("async", "sync"), spec="mode", column=Column("mode", 8)
    )
    jitter: float = key(
        0.5,
        "task duration 1 + U(-jitter, jitter), jitter in [0, 1)",
        between(0, 1, hi_open=True),
        param="jitter",
        column=Column("jitter", 9),
    )
    latency: float = key(
        0.0,
        "others see a measurement this long after it completes",
        at_least(0),
        param="latency",
        column=Column("latency", 10),
    )
    p_drop: float = key(
        0.0,
        "probability a measurement never reaches another agent",
        between(0, 1),
        param="p_drop",
        column=Column("p_drop", 11),
    )
    sense_time: float = key(1.0, "base task duration", above(0), param="sense_time")
    speed: float | None = key(
        None,
        "metres per time unit; null = travel takes no time (durations\n"
        "are sense_time * (1 + U(-jitter, jitter)) + distance / speed)",
        Check(lambda v: v > 0, "null (travel takes no time) or a number > 0"),
        param=Param("inv_speed", arg="speed", **SPEED),
    )
    fail_rate: float = key(
        0.0,
        "agents fail for good at Exponential(fail_rate) times (0: never)",
        at_least(0),
        param="fail_rate",
    )
    fail_times: tuple = key(
        (),
        "or at configured times, agents 0, 1, ... (null: never)",
        each(lambda t: t >= 0, "a list of times >= 0 (null: never fails)"),
        item=float,
        param=Param("fail_times", "floats", **FAIL_TIMES),
    )
    J_max: int | None = key(
        None,
        "async: pad the agent axis to J_max slots, so a sweep over J <= J_max\n"
        "compiles once (results identical to the unpadded run)",
    )
    memory_mb: float = key(
        4096, "device memory bound: bigger cells run in chunks of trials", above(0)
    )
    max_decisions: float = key(
        1e8,
        "refuse a cell of more decisions (trials x T, each weighed by its work: grid,\n"
        "sbl.em_iters, cast.simulations, world.max_steps) than this before any work, with\n"
        "an estimate of its time; raise it to run such a cell",
        above(0),
    )
    check_actions: bool = key(
        True,
        "refuse a run whose policy returned an action outside its table or\n"
        "with no valid slot, or decided from a non-finite belief (a flag per trial)",
        spec="check_actions",
    )
    budget: float | None = key(
        None,
        "mission time (model §13): a task ending after it never completes, and\n"
        "the metrics repeat their last value; null = no limit (T measurements)",
        Check(lambda v: v > 0, "null (no limit) or a time > 0"),
        param=Param("budget", **INF_IS_NONE),
        column=Column("budget", 22),
    )


@dataclass(frozen=True)
class NoiseConf:
    """Depth bands (model §2): slot row b has noise variance sigma2 * band_scale[b]."""

    model: str = key(
        "one_sided",
        "one_sided (clipped, detector-like) | gaussian",
        one_of("one_sided", "gaussian"),
        spec=SpecField("one_sided", to=lambda v: v == "one_sided", back=_noise_model),
        param=Param("one_sided", "bool", of=lambda v: v == "one_sided"),
        column=Column("noise_model", 7),
    )
    sigma2: float | None = key(
        0.005, "band-0 noise variance", above(0), param="sigma2", column=Column("sigma2", 5)
    )
    band_scale: tuple | None = key(
        (1.0, 4.0, 9.0),
        "per-band variance multipliers",
        each(lambda x: x > 0, "a list of 3 finite numbers > 0", length=3),
        item=float,
        param=Param("band_scale", "floats"),
        column=Column("band_scale", 6),
    )
    samples: str | None = key(
        None, "a CSV of (distance, confidence) samples replaces sigma2/band_scale"
    )
    detect_threshold: float | None = key(
        None,
        "readings y <= this are reported as 0 (model §13); null = off",
        param=Param("detect_threshold", to=none_to(-math.inf), back=_inf_none),
        column=Column("detect_threshold", 23),
    )


@dataclass(frozen=True)
class SensingConf:
    """Pyramid field-of-view sensing (model §2): 12 one-hot readings per action."""

    kind: str = key(
        "pyramid",
        "pyramid (model §2) | region (model §11, sensing=region) | an importable\n"
        "module with make(spec, grid, visibility=None) -> Sensor (nats_jax.sensing);\n"
        "a sensor's own keys sit beside kind (region: sides, shapes)",
        column=Column("sensing", 16),
    )


@dataclass(frozen=True)
class TeamConf:
    """Agents of one kind (model §13: `same` = every agent uses the configured sensing)."""

    kind: str = key(
        "same",
        "same (every agent uses `sensing`, as without a team) | a team's name\n"
        "(conf/team/: ground_aerial); a team's J is the length of `agents`",
        column=Column("team", 17),
    )
    agents: tuple = key(
        (), "sensor per agent slot: ground | aerial (model §13); empty for same", item=str
    )
    scales: tuple = key(
        (), "noise scale c_j per agent (its variances times c_j); empty = all 1", item=float
    )
    speeds: tuple = key(
        (), "speed of agent j as a multiple of sim.speed; empty = all 1", item=float
    )
    aerial_range: int | None = key(
        None, "aerial actions: cells within this many cells (Chebyshev); null = all"
    )


@dataclass(frozen=True)
class WorldConf:
    targets: str = key(
        "uniform",
        "uniform (model §2) | stealthy (model §13: the 40% most concealed cells,\n"
        "by 1 / mean visibility; needs a terrain)",
        one_of("uniform", "stealthy"),
        spec="targets",
        column=Column("targets", 18),
    )
    motion: str = key(
        "static",
        "static (targets never move) | walk (model §16: Poisson steps between events)",
        one_of("static", "walk"),
        spec="motion",
        column=Column("motion", 24),
    )
    move_rate: float = key(
        0.0,
        "walk: steps per time unit of each target (Poisson); 0 = no motion",
        at_least(0),
        param="move_rate",
        column=Column("move_rate", 25),
    )
    max_steps: int = key(
        3,
        "walk: at most this many steps per target between two events (at most 100:\n"
        "a target that walks further between two events is spread over any grid)",
        between(0, MAX_STEPS, "an integer"),
        spec="max_steps",
    )


@dataclass(frozen=True)
class MetricsConf:
    ospa_cutoff: float = key(3.0, "OSPA's cutoff c in cells (order 1; world.motion=walk)", above(0))


@dataclass(frozen=True)
class SBLConf:
    a: float = key(0.1, "InvGamma(a, b) hyperprior on the prior variances", above(0), param="a")
    b: float = key(1.0, "", at_least(0), param="b")
    gamma0: float = key(1.0e8, "EM starts from gamma = gamma0", above(0), param="gamma0")
    em_iters: int = key(
        30, "EM iterations (at most 1000)", between(0, MAX_EM_ITERS, "an integer"), spec="em_iters"
    )
    binarize: bool = key(True, "post-process Thompson samples to {0, mu_s}", spec="binarize")
    forget: float | None = key(
        None,
        "tau (model §16): each reading's 1/s and y/s weigh exp(-age / tau) (policies on\n"
        "cell statistics); null = off (every reading counts for good)",
        Check(lambda v: v > 0, "null (off) or a time > 0"),
        spec="forget",
        column=Column("forget", 26),
    )


@dataclass(frozen=True)
class RewardConf:
    alpha: float = key(
        0.0,
        "travel weight; 0 = no travel term",
        at_least(0),
        param="alpha",
        column=Column("alpha", 12),
    )
    radius: float | None = key(
        None,
        "NATS candidates: actions within this many metres of the agent\n"
        "(the paper's local action set); null = every action (model §4)",
        Check(lambda v: v >= 0, "null (all actions) or metres >= 0"),
        param=Param("radius", **INF_IS_NONE),
        column=Column("radius", 13),
    )
    risk: float = key(
        0.0,
        "STAR's visibility-risk weight w_v (model §13); 0 = no risk term",
        at_least(0),
        param="risk",
        column=Column("risk", 19),
    )
    normalize: str = key(
        "mean",
        "each term of the score over the candidates: mean = x / mean (model §4,\n"
        "the NATS paper) | ptp = (x - min) / (max - min) (model §13, the GUTS/STAR code)",
        one_of("mean", "ptp"),
        spec="normalize",
        column=Column("normalize", 20),
    )
    threat_prior: float = key(
        0.05,
        "STAR's threat level of a cell never read, and the cap where the posterior\n"
        "mean is 0 (model §13; the STAR code's threat_prior_inside_sp)",
        between(0, 1),
        param="threat_prior",
        column=Column("threat_prior", 21),
    )
    cost: float = key(
        0.0,
        "CAST's cost weight lambda: a search step's reward is the error it removes\n"
        "minus lambda x its task duration (model §15; policy=cast)",
        at_least(0),
        param="cost",
        column=Column("cost", 27),
    )


@dataclass(frozen=True)
class CastConf:
    simulations: int = key(
        32,
        "policy=cast: tree-search simulations per decision (model §15; at most 10000:\n"
        "a decision of 10000 takes about 8000 NATS decisions' time)",
        between(1, MAX_SIMULATIONS, "an integer"),
        spec="cast_simulations",
    )
    depth: int = key(
        3,
        "policy=cast: imagined actions per search path (at most 1000)",
        between(1, MAX_DEPTH, "an integer"),
        spec="cast_depth",
    )
    branches: int = key(
        16,
        "policy=cast: a search node's branches: the Pareto front of (expected error,\n"
        "task duration) over its valid actions, then the best by error and by the\n"
        "cost-weighted score (model §15; at most 1024)",
        between(1, MAX_BRANCHES, "an integer"),
        spec="cast_branches",
    )
    branching: str = key(
        "pareto",
        "policy=cast: which actions a node branches over: pareto (the Pareto front of\n"
        "(error, duration), then the best by error and by score) or prior (the best by\n"
        "the prior alone; the ablation of model §15)",
        one_of("pareto", "prior"),
        spec="cast_branching",
    )
    prior_cost: bool = key(
        True,
        "policy=cast: the prior carries lambda x duration/mean(duration) (false: the\n"
        "ablation, the prior is -L/mean(L) - NATS's alpha term alone)",
        spec="cast_prior_cost",
    )


AGGREGATE_KINDS = ("curves", "agents", "sparsity", "travel", "budget", "noise", "cost")  # figures
THRESHOLDS = (0.5, 0.7)  # the recovery levels the tables report times to


@dataclass(frozen=True)
class AggregateConf:
    kind: str = key("curves", "curves | agents | sparsity | travel | budget | noise | cost")
    threshold: float = key(0.7)
    title: str = key("")
    paired: tuple | None = key(None, "[a, b]: also trial-by-trial differences a - b (paired.csv)")


@dataclass(frozen=True)
class ObjectiveConf:
    metric: str | None = key(
        None,
        "what a run returns to a sweeper that optimises (hydra/sweeper=optuna):\n"
        "null = nothing | found_by_budget = targets located within `at` metres of\n"
        "travel per agent | full_recovery = mean full recovery at T = `at`",
        one_of("found_by_budget", "full_recovery"),
    )
    at: float | None = key(None, "the travel budget in metres, or the T")


@dataclass(frozen=True)
class Config:
    """Default run = the paper's synthetic cell (16 x 16, k = 5, J = 4, sigma2 = 0.005)."""

    k: int = key(
        5, "number of targets (0 <= k <= M)", param=Param("k", "int32"), column=Column("k", 3)
    )
    J: int = key(4, "agents", at_least(1, "an integer"), column=Column("J", 4))
    T: int = key(128, "measurements per trial, all agents together (T >= J)", spec="T")
    trials: int = key(
        40, "seeded trials; trial i uses fold_in(PRNGKey(seed), i)", at_least(1, "an integer")
    )
    seed: int = key(0)
    mu_s: float = key(1.0, "target signal", above(0), param="mu_s", column=Column("mu_s", 14))
    precision: str = key("float32", "float32 | float64", one_of("float32", "float64"))
    estimate: str = key(
        "policy",
        "the support the recovery metrics score: policy = model §8 (the SBL\n"
        "estimate mu > max(mu)/2; BinTS's MAP, RSI's declared set), the paper's\n"
        "metric | llr = every cell's likelihood-ratio test of the pooled data\n"
        "under the world's noise model, clip masses exact (nats_jax/llr.py)",
        one_of("policy", "llr"),
        spec="estimate",
        param=Param("llr", "bool", of=lambda v: v == "llr"),
        column=Column("estimate", 15),
    )
    policy: PolicyConf = group(PolicyConf)
    grid: GridConf = group(GridConf)
    terrain: TerrainConf = group(
        TerrainConf, "occlusion by a height map (model §2); none = open ground"
    )
    sim: SimConf = group(SimConf)
    noise: NoiseConf = group(NoiseConf)
    sensing: SensingConf = group(SensingConf)
    team: TeamConf = group(TeamConf)
    world: WorldConf = group(WorldConf)
    metrics: MetricsConf = group(MetricsConf, "metrics for moving targets (model §16)")
    sbl: SBLConf = group(SBLConf)
    reward: RewardConf = group(RewardConf)
    cast: CastConf = group(CastConf, "cost-aware lookahead (model §15; policy=cast)")
    report_T: tuple | None = key(
        None, "recovery printed at these T (in [1, T]); null: T/4, 3T/8, T/2, 3T/4, T", item=int
    )
    thresholds: tuple = key(
        (0.5, 0.7),
        "time to mean full recovery > threshold",
        each(lambda t: 0 < t < 1, "a list of numbers in (0, 1)"),
        item=float,
    )
    progress: bool = key(True, "progress bar on runs longer than ~2 s")
    render: bool = key(False, "also write episode.gif (or .mp4) and episode.png of trial 0")
    figure: bool | None = key(
        None,
        "the cell's recovery.png: null = in single runs only (a multirun's\n"
        "cells get theirs from aggregate --cell-figures); true | false",
    )
    resume: bool = key(
        True,
        "skip when the run folder holds a complete result of the\n"
        "same config and code version; false reruns (--force)",
    )
    aggregate: AggregateConf = group(AggregateConf, "figure drawn when a multirun is aggregated")
    objective: ObjectiveConf = group(ObjectiveConf, "the value a run returns (mean over trials)")


DEFAULTS = Config()


# ---------------------------------------------------------------- who reads each key
# Every key names the parts of a run that read it: a built-in policy's name (conf/policy/:
# only that policy reads it; a user's policy module may read anything a policy can), or
# a component of `config.READERS`: the always-present `run` (the runner and its sizes),
# `world` (targets, signal, noise), `sensor`, `loop` (the event loop: timing,
# communication, faults), `metrics`, `report` (what is printed, stored and drawn) and
# `aggregate`, and the parts a setting switches on (`walk`, `terrain`, `team`, ...). A
# value other than the default that none of its readers in a run reads would run as if
# unset: `config.validate` refuses it (`config.check_readers`), naming the readers.
# tests/test_schema_mapping.py fails for a key without an entry here.
SBL = ("nats", "nats_flat", "star", "cast", "rnd", "point", "ig")  # SBL belief (model §3)
THOMPSON = ("nats", "nats_flat", "star", "cast")  # an SBL Thompson sample (binarized)
SCORE = ("nats", "nats_flat", "star", "nats_exact", "nats_track")  # model §4's score terms
TRAVEL = (*SCORE, "cast")  # the travel term and the candidates (cast: its prior)
SEARCH = ("cast",)  # a search whose steps are priced by their duration (reward.cost)
RISKY = ("star",)  # a score with STAR's risk term always (others where reward.risk > 0)
READ_BY: dict[str, tuple[str, ...]] = {
    "k": ("world",),
    "J": ("loop",),
    "T": ("loop",),
    "trials": ("run",),
    "seed": ("run",),
    "mu_s": ("world",),
    "precision": ("run",),
    "estimate": ("metrics",),
    "policy.name": ("loop",),
    "grid.n1": ("world",),
    "grid.n2": ("world",),
    "grid.cell_size": ("sensor",),  # metres of travel
    "grid.start_cell": ("loop",),
    "terrain.kind": ("world",),
    "terrain.path": ("file terrain",),
    "terrain.seed": ("generated terrain",),
    "terrain.relief_m": ("generated terrain",),
    "terrain.fine_size": ("terrain",),
    "terrain.observer_height": ("terrain",),
    "terrain.visible_fraction": ("terrain",),
    "sim.mode": ("loop",),
    "sim.jitter": ("loop",),
    "sim.latency": ("loop",),
    "sim.p_drop": ("loop",),
    "sim.sense_time": ("loop",),
    "sim.speed": ("loop",),
    "sim.fail_rate": ("loop",),
    "sim.fail_times": ("loop",),
    "sim.J_max": ("async",),  # sync rounds are never padded
    "sim.memory_mb": ("run",),
    "sim.max_decisions": ("run",),
    "sim.check_actions": ("run",),
    "sim.budget": ("loop",),
    "noise.model": ("world",),
    "noise.sigma2": ("band noise",),
    "noise.band_scale": ("depth bands",),
    "noise.samples": ("world",),
    "noise.detect_threshold": ("world",),
    "sensing.kind": ("sensor",),
    "team.kind": ("sensor",),
    "team.agents": ("team",),
    "team.scales": ("team",),
    "team.speeds": ("team",),
    "team.aerial_range": ("team",),
    "world.targets": ("world",),
    "world.motion": ("world",),
    "world.move_rate": ("walk",),
    "world.max_steps": ("walk",),
    "metrics.ospa_cutoff": ("walk",),  # OSPA is scored for moving targets only
    "sbl.a": SBL,
    "sbl.b": SBL,
    "sbl.gamma0": SBL,
    "sbl.em_iters": SBL,
    "sbl.binarize": THOMPSON,
    "sbl.forget": ("loop",),  # the loop ages every reading's statistics
    "reward.alpha": TRAVEL,
    "reward.radius": TRAVEL,
    "reward.risk": ("nats", "nats_flat", *RISKY),
    "reward.normalize": SCORE,
    "reward.threat_prior": ("risk term",),
    "reward.cost": ("cast travel",),
    "cast.simulations": SEARCH,
    "cast.depth": SEARCH,
    "cast.branches": SEARCH,
    "cast.branching": SEARCH,
    "cast.prior_cost": SEARCH,
    "report_T": ("report",),
    "thresholds": ("report",),
    "progress": ("report",),
    "render": ("report",),
    "figure": ("report",),
    "resume": ("run",),
    "aggregate.kind": ("aggregate",),
    "aggregate.threshold": ("aggregate",),
    "aggregate.title": ("aggregate",),
    "aggregate.paired": ("aggregate",),
    "objective.metric": ("report",),
    "objective.at": ("objective",),
}
# Spec fields that `config.build` sets from a key and more (J: padded to sim.J_max;
# sensing: with the sensor's own keys), beside `spec_keys`'s: `config.check_spec` checks
# them by the key's rules too.
SPEC_BUILT = {"J": "J", "sensing.kind": "sensing"}


def spec_fields() -> list[tuple[str, str, SpecField | None]]:
    """(dotted key, Spec field, SpecField or None for `SPEC_BUILT`'s) of every Spec field a
    key sets: what `config.check_spec` checks, by the key's rules."""
    out = [(k, f.field, f) for k, f in spec_keys()]
    return out + [(k, name, None) for k, name in SPEC_BUILT.items()]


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


EXTRA = "extra"  # users' own keys live under `extra.` (`+extra.tag=baseline`), unchecked


def is_key(dotted: str) -> bool:
    """A key the schema knows (a leaf or a group), one under `extra.`, or a sensor's own
    key beside `sensing.kind` (the sensor module's `validate` checks those)."""
    if dotted == EXTRA or dotted.startswith((EXTRA + ".", "sensing.")):
        return True
    try:
        _field(dotted)
    except KeyError:
        return False
    return True


def unknown_keys(cfg) -> list[str]:
    """The dotted keys of a (nested) config mapping that the schema does not know, e.g. a
    typo `sim.latncy` (`policy` may be a plain name; anything goes under `extra.`)."""
    from collections.abc import Mapping

    out = []

    def walk(node, prefix):
        for k, v in node.items():
            dotted = f"{prefix}{k}"
            if not is_key(dotted):
                out.append(dotted)
            elif isinstance(v, Mapping) and dotted.split(".")[0] != EXTRA:
                walk(v, dotted + ".")

    walk(cfg, "")
    return out


def suggest(dotted: str) -> str:
    """' (did you mean sim.latency?)' for a near miss of a known key, else ''."""
    import difflib

    def leaves(node, prefix=""):
        for f in dataclasses.fields(node):
            v = getattr(node, f.name)
            yield f"{prefix}{f.name}"
            if dataclasses.is_dataclass(v):
                yield from leaves(v, f"{prefix}{f.name}.")

    keys = list(leaves(DEFAULTS))
    parent, _, leaf = dotted.rpartition(".")
    # A near miss among its siblings (sim.latncy), else the same name in another group
    # (latency -> sim.latency).
    siblings = {k.rpartition(".")[2]: k for k in keys if k.rpartition(".")[0] == parent}
    near = difflib.get_close_matches(leaf, list(siblings), n=1, cutoff=0.75)
    near = [siblings[n] for n in near] or [k for k in keys if k.rpartition(".")[2] == leaf]
    return f" (did you mean {near[0]}?)" if near else ""


def default(dotted: str) -> Any:
    """The default of a dotted key (`"grid.n1"` -> 16)."""
    return _field(dotted)[1]


def leaves(node=None, prefix: str = ""):
    """(dotted key, field) of every key of the schema (groups walked), in order."""
    node = DEFAULTS if node is None else node
    for f in dataclasses.fields(node):
        v = getattr(node, f.name)
        if dataclasses.is_dataclass(v):
            yield from leaves(v, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", f


def param_keys() -> list[tuple[str, Param]]:
    """(dotted key, Param) of every key that sets a traced number, in schema order: what
    `config.make_params` takes and `config.values_of` reads back."""
    return [(k, f.metadata["param"]) for k, f in leaves() if f.metadata.get("param")]


def spec_keys() -> list[tuple[str, SpecField]]:
    """(dotted key, SpecField) of every key that sets a `Spec` field directly (J, the
    terrain, the team and the sensor, which take several keys, are `config.build`'s)."""
    return [(k, f.metadata["spec"]) for k, f in leaves() if f.metadata.get("spec")]


def cell_columns() -> dict[str, str]:
    """Column name -> dotted key of every cell coordinate of the aggregated tables,
    in column order."""
    cols = [(f.metadata["column"], k) for k, f in leaves() if f.metadata.get("column")]
    return {c.name: k for c, k in sorted(cols, key=lambda ck: ck[0].at)}


def number_type(dotted: str) -> type:
    """int or float: the type of a numeric key (validation checks values against it)."""
    return int if str(_field(dotted)[0].type).startswith("int") else float


def as_dict() -> dict:
    """The defaults as plain nested dicts and lists (as a composed config holds them)."""

    def plain(x):
        return list(x) if isinstance(x, tuple) else x

    return dataclasses.asdict(DEFAULTS, dict_factory=lambda kv: {k: plain(v) for k, v in kv})


# conf/config.yaml is written from the schema: `python -m nats_jax.schema --write`
# (tests/test_config.py fails when the file differs). The defaults list and Hydra's own
# settings are not keys of ours; they are written as they stand here.
_HEAD = """\
defaults:
  - policy: nats
  - noise: bands       # bands (model §2) | fitted (model §7, from detector samples)
  - _self_
  - sensing: pyramid   # pyramid (model §2) | region (model §11: s x s squares) | a module
  - team: same         # same (every agent senses alike) | ground_aerial (model §13)
  - experiment: null   # experiment=NAME (conf/experiment/) runs a paper sweep
  - override hydra/launcher: nats_local   # multiruns: batch cells that share a program
  - override hydra/sweeper: nats_basic    # Hydra's basic sweeper, composing once per structure
"""
_TAIL = """\
hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
"""
_GROUP_FILES = {
    "noise": "noise/bands.yaml",
    "sensing": "sensing/pyramid.yaml",
    "team": "team/same.yaml",
}  # groups whose defaults are a group option
_COMMENT_AT = 24  # column of a key's comment


def _scalar(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.1e}" if abs(v) >= 1e6 else repr(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    if isinstance(v, str):
        return v if v and v.replace("_", "").replace(".", "").isalnum() else f'"{v}"'
    return str(v)


def _lines(node, indent: str = "") -> list[str]:
    out, after_group = [], False
    for f in dataclasses.fields(node):
        v, doc = getattr(node, f.name), f.metadata.get("doc", "")
        if dataclasses.is_dataclass(v):
            if f.name in _GROUP_FILES or f.name == "policy":
                continue  # chosen in the defaults list
            out.append("")
            head, body, after_group = f"{indent}{f.name}:", _lines(v, indent + "  "), True
        else:
            if after_group:
                out.append("")
            head, body, after_group = f"{indent}{f.name}: {_scalar(v)}", [], False
        docs = doc.split("\n") if doc else []
        if docs:
            col = max(_COMMENT_AT, len(head) + 2)
            out.append(f"{head.ljust(col)}# {docs[0]}")
            out += [f"{'':{col}}# {d}" for d in docs[1:]]
        else:
            out.append(head)
        out += body
    return out


def yaml_files() -> dict[str, str]:
    """The text of conf/config.yaml and of the group files the schema defines
    (relative path -> text)."""
    doc = (Config.__doc__ or "").strip()
    files = {"config.yaml": f"# {doc}\n{_HEAD}\n" + "\n".join(_lines(DEFAULTS)).lstrip("\n")}
    files["config.yaml"] += "\n\n" + _TAIL
    for name, path in _GROUP_FILES.items():
        node = getattr(DEFAULTS, name)
        files[path] = f"# {type(node).__doc__.strip()}\n" + "\n".join(_lines(node)) + "\n"
    return files


def _conf_dir():
    from importlib.resources import files

    return files("nats_jax.conf")


if __name__ == "__main__":
    import sys

    root = _conf_dir()
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python -m nats_jax.schema --write   (rewrites conf/config.yaml)")
    for path, text in yaml_files().items():
        (root / path).write_text(text)
        print(f"wrote {root / path}")
