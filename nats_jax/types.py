"""Plain pytrees shared across modules: static spec, traced parameters, policy interface."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Protocol

import jax
import numpy as np

from nats_jax.schema import DEFAULTS as _D
from nats_jax.world import ActionTable


@dataclasses.dataclass(frozen=True)
class TerrainSpec:
    """Where the height map comes from and how visibility is judged (static: it fixes
    the action table's validity mask)."""

    kind: str  # "generated" | "file"
    n1: int
    n2: int
    cell_size: float  # metres per coarse cell
    fine_size: float = 5.0  # metres per fine pixel (cell_size / fine_size an integer)
    seed: int = 0  # generated maps
    relief_m: float = 21.0  # generated maps: max - min height
    path: str | None = None  # .npy or GeoTIFF
    observer_height: float = 2.0
    visible_fraction: float = 0.5


@dataclasses.dataclass(frozen=True)
class TeamSpec:
    """A team of sensors over one world (model §13; static): agent slot j has sensor
    kinds[j] ("ground" | "aerial"), noise scale scales[j] (its variances times it) and
    speed speeds[j] (a multiple of sim.speed)."""

    kinds: tuple  # str per agent slot
    scales: tuple  # float per agent slot
    speeds: tuple  # float per agent slot
    aerial_range: int | None = None  # aerial actions within this many cells; None: all
    ground_radius: int = 3  # ground sensor: Chebyshev radius R


@dataclasses.dataclass(frozen=True)
class Spec:
    """Everything that fixes shapes or program structure (static, hashable).

    Changing any field compiles a new program; numbers that only change values live
    in `Params` instead.
    """

    n1: int = _D.grid.n1
    n2: int = _D.grid.n2
    J: int = _D.J
    T: int = _D.T
    policy: str | tuple[str, ...] = _D.policy.name  # a tuple: one program for those
    #                                                policies, Params.policy picks (batch.plan)
    mode: str = _D.sim.mode  # "async" | "sync"
    em_iters: int = _D.sbl.em_iters
    binarize: bool = _D.sbl.binarize
    one_sided: bool | None = _D.noise.model == "one_sided"  # noise: one-sided clipped or
    #                        gaussian; None: each cell's Params.one_sided (traced)
    estimate: str | None = _D.estimate  # the support the metrics score: "policy" | "llr";
    #                                     None: both computed, Params.llr picks (traced)
    cell_size: float = _D.grid.cell_size
    start_cell: int = _D.grid.start_cell  # where every agent stands at time 0
    terrain: TerrainSpec | None = None  # occlusion; None = open ground, all visible
    J_min: int = 0  # sync mode with padded agents: fewest active agents of any cell run
    #                 by this program (sets the number of rounds); 0 means J
    sensing: str = _D.sensing.kind  # sensor module: "pyramid" (model §2), "region"
    #                                 (model §11) or a dotted module (nats_jax.sensing)
    sensor_options: tuple = ()  # the sensor's own keys, sorted ((key, value), ...)
    check_actions: bool = _D.sim.check_actions  # check every decision (nats_jax.checks)
    team: TeamSpec | None = None  # a team of sensors (model §13); None: every agent alike
    targets: str = _D.world.targets  # "uniform" | "stealthy" (model §13, needs a terrain)
    normalize: str = _D.reward.normalize  # the score's terms over the candidates: "mean"
    #                                       (model §4) | "ptp" (model §13)
    motion: str = _D.world.motion  # "static" | "walk" (model §16: targets move)
    max_steps: int = _D.world.max_steps  # walk: steps per target between events, at most
    forget: float | None = _D.sbl.forget  # tau of model §16's forgetting (None: off)
    cast_simulations: int = _D.cast.simulations  # policy=cast: search simulations (model §15)
    cast_depth: int = _D.cast.depth  # policy=cast: imagined actions per search path
    cast_branches: int = _D.cast.branches  # policy=cast: a node's branches (model §15)
    cast_branching: str = _D.cast.branching  # "pareto" or "prior": how they are chosen
    cast_prior_cost: bool = _D.cast.prior_cost  # the prior carries the duration term

    @property
    def M(self) -> int:
        return self.n1 * self.n2


class Params(NamedTuple):
    """Traced numbers: a sweep over any of them reuses the compiled program."""

    k: jax.Array  # int32 (): number of targets
    mu_s: jax.Array  # (): target signal
    sigma2: jax.Array  # (): band-0 noise variance
    band_scale: jax.Array  # (B,): world variance of band b is sigma2 * band_scale[b]
    a: jax.Array  # (): InvGamma shape of the SBL hyperprior
    b: jax.Array  # (): InvGamma scale
    gamma0: jax.Array  # (): initial prior variance
    alpha: jax.Array  # (): travel weight in the NATS score
    radius: jax.Array  # (): NATS candidates lie within this many metres of the agent (inf: all)
    jitter: jax.Array  # (): task duration 1 + U(-jitter, jitter)
    latency: jax.Array  # (): delay before others see a measurement
    p_drop: jax.Array  # (): probability a measurement never reaches another agent
    n_agents: jax.Array  # int32 (): agents taking part, the first n_agents of the J slots
    #                      (J is padded to a sweep's largest J so one program serves all)
    sense_time: jax.Array  # (): base task duration (scaled by the jitter)
    inv_speed: jax.Array  # (): 1/speed, time per metre of travel (0: travel takes no time)
    fail_rate: jax.Array  # (): agents fail at Exponential(fail_rate) times (0: never)
    fail_times: jax.Array  # (F,) configured failure time of agents 0..F-1 (inf: never)
    detect_threshold: jax.Array  # (): readings y <= it are reported as 0 (-inf: off)
    risk: jax.Array  # (): STAR's visibility-risk weight w_v in the NATS score (0: none)
    threat_prior: jax.Array  # (): STAR's threat level of a cell never read (model §13)
    budget: jax.Array  # (): mission time; tasks ending later never complete (inf: none)
    one_sided: jax.Array  # bool (): this cell's noise model, read where the program's spec
    #                       leaves it to the cell (Spec.one_sided None, batch.plan)
    llr: jax.Array  # bool (): this cell scores the llr estimate, read where the spec
    #                 leaves it to the cell (Spec.estimate None)
    cost: jax.Array  # (): CAST's cost weight lambda (model §15; 0: no cost)
    move_rate: jax.Array = 0.0  # (): model §16's steps per time unit of a walking target
    policy: jax.Array = np.int32(0)  # int32 (): the cell's policy, an index into the
    #        program's Spec.policy where that is a tuple (unbatched: one branch runs)

    @property
    def band_var(self):
        return self.sigma2 * self.band_scale


class View(NamedTuple):
    """What one deciding agent knows: its visible statistics and its state.

    `stats` are the sensor's statistics of the readings visible to the agent
    (`nats_jax.sensing`: `CellStats` (prec, hy) (M,) each for one-hot sensors,
    `RowStats` (Z, u) for dense rows); `prec` and `hy` read per-cell statistics."""

    stats: Any  # the sensor's statistics of the visible readings
    pos: jax.Array  # int32 (): cell the agent stands on
    agent: jax.Array  # int32 (): agent index j
    count: jax.Array  # int32 (): decisions this agent made before this one
    clip: Any = None  # (M,) clip evidence of the visible readings (llr.clip_evidence), for
    #                   a belief that reads it (`Policy.clip`); None otherwise

    @property
    def prec(self) -> jax.Array:
        """(M,) sum of 1/s over visible readings per cell (per-cell statistics only)."""
        return self.stats.prec

    @property
    def hy(self) -> jax.Array:
        """(M,) sum of y/s (per-cell statistics only)."""
        return self.stats.hy


class Empty(NamedTuple):
    """A part that is not there (`EMPTY`): a pytree with no leaves, so jit, vmap, scan
    and `jax.tree.map` carry it as they carry `()` and it costs nothing in a program
    (e.g. `simulate.State.log` where no log is kept). Test for it with
    `isinstance(x, Empty)`: a jit round trip rebuilds the instance, so `x is EMPTY` may
    be false for an absent part."""


EMPTY = Empty()


class Belief(Protocol):
    """belief(*stats, params) -> pytree: the policy's posterior of the sensor's
    statistics (e.g. prec, hy (M,) each -> the SBL (mu, var, gamma), (M,) each); a
    belief that reads the clip evidence (`Policy.clip`) is called belief(*stats, params,
    clip), clip (M,)."""

    def __call__(self, *stats_and_params) -> Any: ...


class Decide(Protocol):
    """decide(key, view, params, belief=None) -> int32 (): an action index into the
    sensor's table; the action must be valid for the deciding agent where it stands
    (`Sensor.valid_actions(view.agent, view.pos, params)`)."""

    def __call__(
        self, key: jax.Array, view: View, params: Params, belief: Any = None
    ) -> jax.Array: ...


class Estimate(Protocol):
    """estimate(*stats, params, belief=None) -> bool (M,): the declared support, the
    cells the policy believes hold a target (the recovery metrics compare it); stats
    are the two fields of the sensor's statistics (CellStats or RowStats)."""

    def __call__(self, s1, s2, params: Params, belief: Any = None) -> jax.Array: ...


class BeliefVar(Protocol):
    """belief_var(params) -> (B,): the band variances the belief assumes; a reading in
    band b enters the statistics with weight 1 / belief_var(params)[b]."""

    def __call__(self, params: Params) -> jax.Array: ...


class DecideFn(Protocol):
    """decide_fn(key, view, belief, params) -> int32 (): `policy`'s decision from the
    belief b = belief_fn(*view.stats, params) (computed by `Policy.decide` where the
    caller passes none)."""

    def __call__(self, key: jax.Array, view: View, belief: Any, params: Params) -> jax.Array: ...


class EstimateFn(Protocol):
    """estimate_fn(belief, params) -> bool (M,): `policy`'s declared support from the
    belief b = belief_fn(*stats, params)."""

    def __call__(self, belief: Any, params: Params) -> jax.Array: ...


class Predict(Protocol):
    """predict(stats, clip, dt, params) -> (stats, clip): model §16's prediction of
    moving targets, the statistics (and the clip evidence (M,), None where the belief
    reads none) dt later; applied by the simulator before each update and decision."""

    def __call__(self, stats: Any, clip: Any, dt: jax.Array, params: Params) -> tuple: ...


class Sizes(Protocol):
    """sizes(spec, stats_bytes, row_bytes) -> (key, work, bytes): one agent's decision's
    time relative to NATS's (set by the config key `key`: the refusal names it) and the
    bytes it holds at once beyond the A-sized scores (CAST's search tree), given the
    bytes of the agent's statistics and of one row of row statistics (0: running sums);
    read by the memory and time estimates of `config.validate`, before anything is
    compiled."""

    def __call__(self, spec: Spec, stats_bytes: int, row_bytes: int) -> tuple[str, float, int]: ...


class Policy(NamedTuple):
    """A policy is a sensor's candidate actions plus pure functions.

    The functions are traced: pure JAX (no Python control flow on their array
    arguments, no side effects), and the simulator vmaps them over agents, trials and
    cells. Shapes are per agent and trial (M cells, B bands). `belief`, when passed to
    decide or estimate, equals belief(*stats, params) of the same statistics: the
    simulator passes the pooled posterior when the deciding agent sees all data
    (latency 0, no drops), so one posterior serves the metric and the decision; with
    belief None they compute it. Build one with `policy(...)`. A policy module
    (built-in or external) exposes `make(spec, sensor) -> Policy`.

    The last fields are what the policy declares of itself, in this one place: what it
    needs (`needs`, `clip`, `static_noise_model`, `teams`, `predict`: read by the
    simulator, the sensor check, the config's team check and the sweep's batching) and
    how it shows (`label`, `color`: read by the figures). They do not depend on the cell
    (`nats_jax.policies.declared`).
    """

    table: ActionTable  # candidate actions (the sensor's table)
    belief: Belief
    decide: Decide
    estimate: Estimate
    belief_var: BeliefVar
    sensor: Any = None  # the nats_jax.sensing.Sensor it acts with (None: the spec's)
    needs: str | None = None  # statistics family its belief reads ("cells"; None: any)
    clip: bool = False  # the belief reads the clip evidence: belief(*stats, params, clip),
    #                     and its View carries the agent's clip sums (View.clip)
    static_noise_model: bool = False  # one program per noise model in a sweep (batch.plan):
    #                                   with the model traced its arrays would differ
    predict: Predict | None = None  # model §16's prediction of moving targets (None:
    #                                 a static belief)
    label: str | None = None  # its name in figures (None: the policy's name)
    color: str | None = None  # its colour in figures, a matplotlib colour (None: any)
    teams: bool = False  # it reads the per-agent readings of a team (the Sensor methods by
    #                      agent, model §13); a built-in without it is refused with a team
    sizes: Sizes | None = None  # its decision's time and memory (None: work 1, no bytes)


def policy(
    table: ActionTable,
    belief_fn: Belief,
    decide_fn: DecideFn,
    estimate_fn: EstimateFn,
    belief_var: BeliefVar,
    *,
    sensor=None,
    needs: str | None = None,
    static_noise_model: bool = False,
    label: str | None = None,
    color: str | None = None,
    teams: bool = False,
    sizes: Sizes | None = None,
) -> Policy:
    """A Policy from decide_fn(key, view, b, params) and estimate_fn(b, params), which take
    the belief b = belief_fn(*stats, params); it is computed when the caller passes none.
    sensor: the Sensor the policy acts with (`nats_jax.sensing`; its table is `table`);
    needs: "cells" where the belief reads per-cell sums (refused with other sensors);
    static_noise_model, label, color, teams, sizes: the `Policy` fields of those names."""

    def decide(key, view: View, params, belief=None):
        b = belief_fn(*view.stats, params) if belief is None else belief
        return decide_fn(key, view, b, params)

    def estimate(s1, s2, params, belief=None):  # the two fields of CellStats / RowStats
        return estimate_fn(belief_fn(s1, s2, params) if belief is None else belief, params)

    return Policy(
        table=table,
        belief=belief_fn,
        decide=decide,
        estimate=estimate,
        belief_var=belief_var,
        sensor=sensor,
        needs=needs,
        static_noise_model=static_noise_model,
        label=label,
        color=color,
        teams=teams,
        sizes=sizes,
    )
