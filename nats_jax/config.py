"""Config -> (Spec, Params) with validation (bad input fails early, one clear line).

Hydra composes a DictConfig; this module unpacks it into plain Python numbers before
anything is traced, checks every field, and raises ConfigError naming the key, the
bad value and what is allowed.
"""

from __future__ import annotations

import functools
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from nats_jax import schema
from nats_jax.types import Params, Spec, TerrainSpec
from nats_jax.world import N_BANDS, fov_table, make_grid


class ConfigError(ValueError):
    """Bad configuration value; str() is one line: key, value, what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str):
        super().__init__(f"invalid config: {key}={value!r}; allowed: {allowed}")
        self.key, self.value, self.allowed = key, value, allowed


_SCHEMA = object()
_D = schema.DEFAULTS


def _get(cfg: Mapping, dotted: str, default=_SCHEMA):
    """cfg's value of a dotted key; where cfg lacks it, `default`, by default the
    schema's (nats_jax.schema: the one home of the defaults)."""
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return schema.default(dotted) if default is _SCHEMA else default
        node = node[part]
    return node


ESTIMATES = ("policy", "llr")  # the `estimate` key: DESIGN 8's, or nats_jax.llr's
INT_MAX = 2**31 - 1  # integers are int32 on the device


def _number(v, kind=float):
    """v as a finite float, or as an int in the int32 range; None if it is not one
    (bools and strings are not numbers: `resume=maybe` or `'5'` must not pass)."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
        return None
    if kind is int:
        return int(v) if v == int(v) and abs(v) <= INT_MAX else None
    return float(v)


def _num(cfg, key):
    """cfg's number at key, of the schema's type (int or float), checked."""
    kind = schema.number_type(key)
    v = _get(cfg, key)
    out = _number(v, kind)
    if out is None:
        raise ConfigError(
            key,
            v,
            f"an integer in [-{INT_MAX + 1}, {INT_MAX}]" if kind is int else "a finite number",
        )
    return out


def _list(cfg, key, kind, allowed: str) -> list:
    """A list of numbers of `kind` (see `_number`); None elements stay None."""
    v = _get(cfg, key)
    if isinstance(v, (str, bytes)) or not isinstance(v, Sequence):
        raise ConfigError(key, v, allowed)
    out = [None if x is None else _number(x, kind) for x in v]
    if any(o is None and x is not None for o, x in zip(out, v)):
        raise ConfigError(key, list(v), allowed)
    return out


def _bool(cfg, key) -> bool:
    v = _get(cfg, key)
    _check(isinstance(v, bool), key, v, "true, false")
    return v


def _check(ok: bool, key: str, value, allowed: str):
    if not ok:
        raise ConfigError(key, value, allowed)


class Run(NamedTuple):
    """Everything a run needs, validated (from `build`)."""

    spec: Spec  # static: shapes and program structure (J: agent slots, maybe padded)
    params: Params  # traced numbers
    trials: int
    seed: int
    k: int
    J: int  # agents taking part
    memory_mb: float  # device-memory bound (trials run in chunks beyond it)
    precision: str  # float32 | float64
    report_T: list[int]  # T at which the summary reports recovery
    thresholds: list[float]  # time-to-threshold levels


def build(cfg: Mapping) -> Run:
    """A validated Run from a (Dict)Config with the keys of conf/config.yaml (keys it
    lacks take the schema's defaults)."""
    n1 = _num(cfg, "grid.n1")
    n2 = _num(cfg, "grid.n2")
    _check(n1 >= 1, "grid.n1", n1, "an integer >= 1")
    _check(n2 >= 1, "grid.n2", n2, "an integer >= 1")
    M = n1 * n2
    cell_size = _num(cfg, "grid.cell_size")
    _check(cell_size > 0, "grid.cell_size", cell_size, "a number > 0")
    memory_mb = _num(cfg, "sim.memory_mb")
    _check(memory_mb > 0, "sim.memory_mb", memory_mb, "a number > 0")
    # The action table (4 M actions) must exist before the full estimate of
    # `_check_memory` can be made; this lower bound of it (its per-action temporaries,
    # 16 floats each, see runner.bytes_per_trial) keeps a huge grid from allocating.
    _check(
        M * 4 * 16 * 4 <= memory_mb * 2**20,
        "grid.n1",
        n1,
        f"a grid whose action table fits in sim.memory_mb={memory_mb:g} MB "
        f"(grid.n1 x grid.n2 = {n1} x {n2} needs more)",
    )
    if not fov_table(make_grid(n1, n2)).any_valid.any():
        raise ConfigError(
            "grid.n1",
            n1,
            f"a grid with at least one valid action "
            f"(grid.n1 x grid.n2 = {n1} x {n2} has none; use n1 >= 2 or n2 >= 2)",
        )
    start = _num(cfg, "grid.start_cell")
    _check(0 <= start < M, "grid.start_cell", start, f"a cell index in [0, {M - 1}]")

    k = _num(cfg, "k")
    _check(0 <= k <= M, "k", k, f"an integer in [0, M={M}]")
    J = _num(cfg, "J")
    _check(J >= 1, "J", J, "an integer >= 1")
    T = _num(cfg, "T")
    _check(T >= J, "T", T, f"an integer >= J={J}")
    trials = _num(cfg, "trials")
    _check(trials >= 1, "trials", trials, "an integer >= 1")
    _num(cfg, "seed")

    policy = _get(cfg, "policy.name", _get(cfg, "policy", _D.policy.name))
    _check(isinstance(policy, str) and policy != "", "policy", policy, _policies_allowed())

    mode = _get(cfg, "sim.mode")
    _check(mode in ("async", "sync"), "sim.mode", mode, "async, sync")
    jitter = _num(cfg, "sim.jitter")
    _check(0 <= jitter < 1, "sim.jitter", jitter, "a number in [0, 1)")
    latency = _num(cfg, "sim.latency")
    _check(latency >= 0, "sim.latency", latency, "a number >= 0")
    p_drop = _num(cfg, "sim.p_drop")
    _check(0 <= p_drop <= 1, "sim.p_drop", p_drop, "a number in [0, 1]")
    J_max = _get(cfg, "sim.J_max")
    if J_max is not None:
        J_max = _num(cfg, "sim.J_max")
        _check(J_max >= J, "sim.J_max", J_max, f"null or an integer >= J={J}")
    sense_time = _num(cfg, "sim.sense_time")
    _check(sense_time > 0, "sim.sense_time", sense_time, "a number > 0")
    speed = _get(cfg, "sim.speed")
    if speed is not None:
        speed = _num(cfg, "sim.speed")
        _check(speed > 0, "sim.speed", speed, "null (travel takes no time) or a number > 0")
    fail_rate = _num(cfg, "sim.fail_rate")
    _check(fail_rate >= 0, "sim.fail_rate", fail_rate, "a number >= 0")
    fail_times = _list(cfg, "sim.fail_times", float, "a list of finite times or nulls")
    _check(
        len(fail_times) <= J and all(t is None or t >= 0 for t in fail_times),
        "sim.fail_times",
        fail_times,
        f"at most J={J} times >= 0 (null: never fails)",
    )

    mu_s = _num(cfg, "mu_s")
    _check(mu_s > 0, "mu_s", mu_s, "a number > 0")
    samples = _get(cfg, "noise.samples")
    if samples:
        path = samples_path(samples)
        _check(
            path is not None,
            "noise.samples",
            samples,
            "a CSV file of distance,confidence samples (relative to the working folder "
            "or the repository)",
        )
        from nats_jax import noise_model

        try:
            band_var = fitted_band_variances(path, cell_size, mu_s)
        except ValueError as e:
            raise ConfigError("noise.samples", samples, f"readable samples ({e})") from None
        # A degenerate sample set (every confidence at mu_s, say) fits no curve.
        _check(
            all(math.isfinite(v) and v > 0 for v in band_var),
            "noise.samples",
            samples,
            f"samples whose fitted band variances are finite and > 0 (fitted {band_var} "
            f"from {path})",
        )
        sigma2, scale = noise_model.to_sigma2_band_scale(band_var)
    else:
        sigma2 = _num(cfg, "noise.sigma2")
        _check(sigma2 > 0, "noise.sigma2", sigma2, "a number > 0")
        allowed = f"a list of {N_BANDS} finite numbers > 0"
        scale = _list(cfg, "noise.band_scale", float, allowed)
        _check(
            len(scale) == N_BANDS and all(x is not None and x > 0 for x in scale),
            "noise.band_scale",
            scale,
            allowed,
        )
    model = _get(cfg, "noise.model")
    _check(model in ("one_sided", "gaussian"), "noise.model", model, "one_sided, gaussian")
    estimate = _get(cfg, "estimate")
    _check(estimate in ESTIMATES, "estimate", estimate, ", ".join(ESTIMATES))
    terrain = _terrain(cfg, n1, n2, cell_size)

    a = _num(cfg, "sbl.a")
    _check(a > 0, "sbl.a", a, "a number > 0")
    b = _num(cfg, "sbl.b")
    _check(b >= 0, "sbl.b", b, "a number >= 0")
    gamma0 = _num(cfg, "sbl.gamma0")
    _check(gamma0 > 0, "sbl.gamma0", gamma0, "a number > 0")
    em_iters = _num(cfg, "sbl.em_iters")
    _check(em_iters >= 0, "sbl.em_iters", em_iters, "an integer >= 0")
    binarize = _bool(cfg, "sbl.binarize")
    alpha = _num(cfg, "reward.alpha")
    _check(alpha >= 0, "reward.alpha", alpha, "a number >= 0")
    radius = _get(cfg, "reward.radius")
    if radius is not None:
        radius = _num(cfg, "reward.radius")
        _check(radius >= 0, "reward.radius", radius, "null (all actions) or metres >= 0")
    precision = _get(cfg, "precision")
    _check(precision in ("float32", "float64"), "precision", precision, "float32, float64")
    thresholds = _reporting(cfg, T)
    sensing, sides = _sensing(cfg, n1, n2, policy, model, gamma0, precision, terrain)

    # Agent slots: padded to sim.J_max in async mode so that a sweep over J shares one
    # program (sync rounds would pay for the idle slots, so sync is never padded).
    slots = J_max if (J_max is not None and mode == "async") else J
    spec = Spec(
        n1=n1,
        n2=n2,
        J=slots,
        T=T,
        policy=policy,
        mode=mode,
        em_iters=em_iters,
        binarize=binarize,
        one_sided=model == "one_sided",
        estimate=estimate,
        cell_size=cell_size,
        start_cell=start,
        terrain=terrain,
        sensing=sensing,
        sides=sides,
    )
    params = make_params(
        k=k,
        mu_s=mu_s,
        sigma2=sigma2,
        band_scale=scale,
        a=a,
        b=b,
        gamma0=gamma0,
        alpha=alpha,
        radius=radius,
        jitter=jitter,
        latency=latency,
        p_drop=p_drop,
        n_agents=J,
        sense_time=sense_time,
        speed=speed,
        fail_rate=fail_rate,
        fail_times=fail_times,
    )
    from nats_jax.policies import PolicyError

    try:  # the first build of the policy: a bad external module is refused here
        _check_memory(spec, params, trials, memory_mb)
    except PolicyError as e:
        raise ConfigError("policy", policy, f"{_policies_allowed()} ({e})") from None
    return Run(
        spec=spec,
        params=params,
        trials=trials,
        seed=_num(cfg, "seed"),
        k=k,
        J=J,
        memory_mb=memory_mb,
        precision=precision,
        report_T=report_points(cfg, T),
        thresholds=thresholds,
    )


def _policies_allowed() -> str:
    from nats_jax.policies import available

    return (
        f"{', '.join(available())}, or an importable module exposing "
        f"make(spec, grid, visibility=None) -> Policy"
    )


def report_points(cfg: Mapping, T: int) -> list[int]:
    """The T at which the summary reports recovery: `report_T`, or by default (null)
    T/4, 3T/8, T/2, 3T/4 and T (32, 48, 64, 96, 128 for T = 128)."""
    given = _get(cfg, "report_T")
    if given is not None:
        return [int(t) for t in given]
    return sorted({max(1, round(T * f)) for f in (0.25, 0.375, 0.5, 0.75, 1.0)})


def _sensing(cfg, n1, n2, policy, model, gamma0, precision, terrain):
    """(kind, sides) of the sensing model; region sensing (DESIGN 11) reads plain
    Gaussian noise, runs the policies with a dense-row variant, and in float32 needs
    gamma0 <= region.GAMMA0 (its E-step cancels beyond, see nats_jax/region.py)."""
    from nats_jax import region
    from nats_jax.policies import REGION, available

    kind = _get(cfg, "sensing.kind")
    _check(kind in ("pyramid", "region"), "sensing.kind", kind, "pyramid, region")
    allowed = "a list of integer square sides >= 1"
    sides = _list(cfg, "sensing.sides", int, allowed)
    _check(all(x is not None and x >= 1 for x in sides), "sensing.sides", sides, allowed)
    if kind == "pyramid":
        return kind, tuple(region.SIDES)  # unused: one program whatever the list says
    fit = region.squares(n1, n2, sides).sides
    _check(
        len(fit) > 0,
        "sensing.sides",
        sides,
        f"at least one side <= min(grid.n1, grid.n2) = {min(n1, n2)}",
    )
    _check(
        model == "gaussian",
        "noise.model",
        model,
        "gaussian with sensing=region (a region reading is x . beta + N(0, sigma2))",
    )
    _check(
        policy not in available() or policy in REGION,
        "policy",
        policy,
        f"{', '.join(REGION)} or an external module with sensing=region",
    )
    _check(
        policy != "point" or fit[0] == 1,
        "sensing.sides",
        sides,
        "a list starting with 1 for policy=point (it senses the side-1 squares)",
    )
    _check(
        precision == "float64" or gamma0 <= region.GAMMA0,
        "sbl.gamma0",
        gamma0,
        f"<= {region.GAMMA0:g} with sensing=region in float32 (precision=float64 for more)",
    )
    _check(terrain is None, "terrain.kind", _get(cfg, "terrain.kind"), "none with sensing=region")
    estimate = _get(cfg, "estimate")
    _check(
        estimate == "policy",
        "estimate",
        estimate,
        "policy with sensing=region (llr scores one-hot readings)",
    )
    _check(not _get(cfg, "render"), "render", _get(cfg, "render"), "false with sensing=region")
    return kind, fit


def _reporting(cfg, T: int):
    """Keys that change only what is reported or how: checked like the others, so that
    a bad one fails before the simulation and not after it."""
    if _get(cfg, "report_T") is not None:
        allowed = f"null or a list of integers in [1, T={T}]"
        report = _list(cfg, "report_T", int, allowed)
        _check(all(1 <= t <= T for t in report), "report_T", report, allowed)
    allowed = "a list of numbers in (0, 1)"
    thresholds = _list(cfg, "thresholds", float, allowed)
    _check(all(0 < t < 1 for t in thresholds), "thresholds", thresholds, allowed)
    for key in ("progress", "resume", "render"):
        _bool(cfg, key)
    figure = _get(cfg, "figure")
    _check(figure is None or isinstance(figure, bool), "figure", figure, "null, true, false")
    from nats_jax.aggregate import KINDS, THRESHOLDS

    kind = _get(cfg, "aggregate.kind")
    _check(kind in KINDS, "aggregate.kind", kind, ", ".join(KINDS))
    thr = _num(cfg, "aggregate.threshold")
    _check(thr in THRESHOLDS, "aggregate.threshold", thr, ", ".join(map(str, THRESHOLDS)))
    paired = _get(cfg, "aggregate.paired")
    two = isinstance(paired, Sequence) and not isinstance(paired, str) and len(paired) == 2
    _check(
        paired is None or (two and all(isinstance(p, str) for p in paired)),
        "aggregate.paired",
        paired,
        "null or two policy names [a, b]",
    )
    return thresholds


def _check_memory(spec: Spec, params: Params, trials: int, memory_mb: float):
    """Refuses a cell that cannot run before anything is compiled: one trial must fit in
    sim.memory_mb (bigger cells run in chunks of trials, but never less than one), and
    the records of all trials (kept on the host, about twice while they are written)
    in the machine's memory."""
    from nats_jax.runner import bytes_per_trial

    mb = bytes_per_trial(spec, params) / 2**20
    _check(
        mb <= memory_mb,
        "sim.memory_mb",
        memory_mb,
        f"at least {mb:,.0f} MB, what one trial of this cell needs ({spec.n1} x {spec.n2} "
        f"grid, J={spec.J}, T={spec.T}); or a smaller cell",
    )
    isz = jnp.dtype(jnp.result_type(float)).itemsize
    # Record fields per measurement: full (bool), found, agent, action (int32), partial,
    # time (float) and travel (float per agent).
    host_mb = 2 * trials * spec.T * (1 + 3 * 4 + (2 + spec.J) * isz) / 2**20
    machine_mb = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**20
    _check(
        host_mb <= machine_mb,
        "trials",
        trials,
        f"a number whose records fit in this machine's {machine_mb:,.0f} MB "
        f"(these need about {host_mb:,.0f} MB at T={spec.T}, J={spec.J})",
    )


def _terrain(cfg, n1: int, n2: int, cell_size: float) -> TerrainSpec | None:
    kind = _get(cfg, "terrain.kind")
    _check(kind in ("none", "generated", "file"), "terrain.kind", kind, "none, generated, file")
    if kind == "none":
        return None
    fine = _num(cfg, "terrain.fine_size")
    ratio = cell_size / fine if fine > 0 else 0
    _check(
        fine > 0 and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9 * ratio,
        "terrain.fine_size",
        fine,
        f"a number > 0 dividing grid.cell_size={cell_size:g}",
    )
    path = _get(cfg, "terrain.path")
    if kind == "file":
        _check(
            isinstance(path, str) and os.path.isfile(path),
            "terrain.path",
            path,
            "an existing .npy or GeoTIFF height map file",
        )
        from nats_jax.terrain import file_terrain

        try:
            file_terrain(os.path.abspath(path), n1, n2, cell_size, fine)
        except ValueError as e:
            raise ConfigError("terrain.path", path, f"a valid height map ({e})") from None
    height = _num(cfg, "terrain.observer_height")
    _check(height >= 0, "terrain.observer_height", height, "a number >= 0")
    frac = _num(cfg, "terrain.visible_fraction")
    _check(0 < frac <= 1, "terrain.visible_fraction", frac, "a number in (0, 1]")
    relief = _num(cfg, "terrain.relief_m")
    _check(relief >= 0, "terrain.relief_m", relief, "a number >= 0")
    return TerrainSpec(
        kind=kind,
        n1=n1,
        n2=n2,
        cell_size=cell_size,
        fine_size=fine,
        seed=_num(cfg, "terrain.seed"),
        relief_m=relief,
        path=None if path is None else os.path.abspath(str(path)),
        observer_height=height,
        visible_fraction=frac,
    )


def samples_path(name: str) -> str | None:
    """A samples file given relative to the working folder or to the repository."""
    for base in (os.getcwd(), os.path.dirname(os.path.dirname(os.path.abspath(__file__)))):
        path = os.path.join(base, str(name))
        if os.path.isfile(path):
            return os.path.abspath(path)
    return None


@functools.lru_cache(maxsize=8)
def fitted_noise(path: str, mu_s: float):
    """(distances, confidences, fitted curve) of a samples file (DESIGN 7), fitted once
    per process for all jobs and for the plot."""
    from nats_jax import noise_model

    d, c = noise_model.load_samples(path, mu_s)
    return d, c, noise_model.fit(d, c, mu_s)[0]


def fitted_band_variances(path: str, cell_size: float, mu_s: float) -> tuple[float, ...]:
    """Band variances from the depth-noise curve fitted to a samples file."""
    from nats_jax import noise_model

    params = fitted_noise(path, mu_s)[2]
    return tuple(float(v) for v in noise_model.band_variances(params, cell_size))


def make_params(
    *,
    k=_D.k,
    mu_s=_D.mu_s,
    sigma2=_D.noise.sigma2,
    band_scale=_D.noise.band_scale,
    a=_D.sbl.a,
    b=_D.sbl.b,
    gamma0=_D.sbl.gamma0,
    alpha=_D.reward.alpha,
    radius=_D.reward.radius,
    jitter=_D.sim.jitter,
    latency=_D.sim.latency,
    p_drop=_D.sim.p_drop,
    n_agents=None,
    sense_time=_D.sim.sense_time,
    speed=_D.sim.speed,
    fail_rate=_D.sim.fail_rate,
    fail_times=_D.sim.fail_times,
) -> Params:
    """Traced parameters as arrays of the current default float dtype (set x64 first);
    defaults those of the schema (the paper's cell).

    n_agents None means every one of the spec's J agent slots takes part; speed None
    means travel takes no time; radius None means every action is a candidate;
    fail_times lists agents 0, 1, ...'s failure times (None or inf: never)."""
    f = jnp.result_type(float)
    num = lambda x: jnp.asarray(x, f)  # noqa: E731
    return Params(
        k=jnp.asarray(k, jnp.int32),
        mu_s=num(mu_s),
        sigma2=num(sigma2),
        band_scale=num(np.asarray(band_scale, float)),
        a=num(a),
        b=num(b),
        gamma0=num(gamma0),
        alpha=num(alpha),
        radius=num(np.inf if radius is None else radius),
        jitter=num(jitter),
        latency=num(latency),
        p_drop=num(p_drop),
        n_agents=jnp.asarray(2**30 if n_agents is None else n_agents, jnp.int32),
        sense_time=num(sense_time),
        inv_speed=num(0.0 if not speed else 1.0 / speed),
        fail_rate=num(fail_rate),
        fail_times=num(
            np.array([np.inf if t is None else t for t in fail_times], dtype=float).reshape(-1)
        ),
    )
