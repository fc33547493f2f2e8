"""Config -> (Spec, Params) with validation (bad input fails early, one clear line).

Hydra composes a DictConfig; this module unpacks it into plain Python numbers before
anything is traced, checks every field, and raises ConfigError naming the key, the
bad value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import checks, schema
from nats_jax.schema import ConfigError  # noqa: F401  (defined beside the rules it reports)
from nats_jax.types import Params, Spec, TeamSpec, TerrainSpec
from nats_jax.world import make_grid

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


ESTIMATES = ("policy", "llr")  # the `estimate` key: model §8's, or nats_jax.llr's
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


def read(cfg: Mapping) -> dict:
    """Every schema key's value in cfg (its default where cfg lacks it), of the key's
    type: numbers finite (ints in the int32 range), booleans, lists of numbers; null
    only where the key may be null. ConfigError (one line) for a value of the wrong type."""
    out = {}
    for k, f in schema.leaves():
        kind = str(f.type)
        nullable = "None" in kind or f.default is None
        v = _get(cfg, k)
        if k == "policy.name":
            v = _get(cfg, "policy.name", _get(cfg, "policy", _D.policy.name))
        if v is None and nullable:
            out[k] = None
        elif kind.startswith(("int", "float")):
            out[k] = _num(cfg, k)
        elif kind.startswith("bool"):
            out[k] = _bool(cfg, k)
        elif kind.startswith("tuple") and f.metadata.get("item") is str:
            ok = isinstance(v, Sequence) and not isinstance(v, (str, bytes))
            _check(ok and all(isinstance(x, str) for x in v), k, v, "a list of names")
            out[k] = list(v)
        elif kind.startswith("tuple"):
            check = f.metadata.get("check")
            item = f.metadata.get("item") or float
            allowed = check.allowed if check else f"a list of {item.__name__}s"
            out[k] = _list(cfg, k, item, allowed)
        else:
            out[k] = v
    return out


def check_keys(values: Mapping[str, Any]):
    """The one loop over the keys' own rules (`check=` beside each key in
    nats_jax/schema.py): ConfigError naming the first key whose value breaks its rule.
    Null values of nullable keys are not checked; keys `values` lacks are skipped."""
    for k, f in schema.leaves():
        check = f.metadata.get("check")
        if check is not None and k in values and values[k] is not None:
            v = values[k]
            _check(check.ok(v), k, list(v) if isinstance(v, tuple) else v, check.allowed)


def values_of(spec: Spec, params: Params) -> dict:
    """The config keys' values that a (Spec, Params) pair holds (what `nats_jax.make`
    validates for API users): the inverse of build's mapping, up to float rounding, read
    from the schema's targets (`schema.param_keys`, `schema.spec_keys`; a key that sets
    both, such as noise.model, is read from the Spec)."""
    out = {}
    for dotted, p in schema.param_keys():
        x = np.asarray(getattr(params, p.field))
        out[dotted] = p.back(x) if p.back else _BACK[p.dtype](x)
    for dotted, f in schema.spec_keys():
        x = getattr(spec, f.field)
        out[dotted] = f.back(x) if f.back else x
    out["J"] = min(spec.J, int(np.asarray(params.n_agents)))
    out["precision"] = "float64" if params.gamma0.dtype == np.float64 else "float32"
    return out


_BACK = {  # a traced number's config value where its key names no conversion
    "float": lambda x: float(x),
    "int32": lambda x: int(x),
    "bool": lambda x: bool(x),
    "floats": lambda x: tuple(float(t) for t in x.ravel()),
}


def validate(spec: Spec, params: Params, values: Mapping | None = None, trials: int = 1,
             memory_mb: float = _D.sim.memory_mb):  # fmt: skip
    """The one validation of a cell, for `build` and for the Python API
    (`nats_jax.make(spec, params)`): every key's own rule (`check_keys`, of `values`,
    by default those the spec and params hold), the rules across keys, the sensor's
    own rules (its module's `validate`), then the sensor and the policy are built (a
    bad module, a policy that needs other statistics, and a cell that does not fit
    sim.memory_mb are refused here). ConfigError, one line, for the first broken rule."""
    from nats_jax import sensing
    from nats_jax.policies import PolicyError
    from nats_jax.sensing import SensorError

    check_spec(spec)
    v = values_of(spec, params) if values is None else dict(values)
    check_keys(v)
    n1, n2, M, J, T = spec.n1, spec.n2, spec.M, v["J"], spec.T
    # The action table must exist before the full estimate of `_check_memory` can be
    # made; this lower bound of it (4 M actions of 16 floats, see
    # runner.bytes_per_trial) keeps a huge grid from allocating.
    _check(
        M * 4 * 16 * 4 <= memory_mb * 2**20,
        "grid.n1",
        n1,
        f"a grid whose action table fits in sim.memory_mb={memory_mb:g} MB "
        f"(grid.n1 x grid.n2 = {n1} x {n2} needs more)",
    )
    # The sensor's own rules and its action table come first: a grid with no action
    # is the first thing wrong with it (before k <= M, say).
    _check_sensor(spec, params)
    try:
        sensor = sensing.load(spec, make_grid(n1, n2, spec.cell_size), _visibility(spec.terrain))
        if spec.team is None and spec.sensing not in sensing.BUILTIN:  # a user's sensor
            sensing.check_sensor(sensor, spec, params)
    except SensorError as e:
        raise ConfigError("sensing.kind", spec.sensing, f"{_sensors_allowed()} ({e})") from None
    if not sensor.table.any_valid.any():
        raise ConfigError(
            "grid.n1",
            n1,
            f"a grid with at least one valid action of sensor {sensor.name!r} "
            f"(grid.n1 x grid.n2 = {n1} x {n2} has none; use n1 >= 2 or n2 >= 2)",
        )
    _check_team(spec, params, v)
    _check_unused(spec, v)
    if v.get("render"):
        _check_render(spec, sensor)
    start = v["grid.start_cell"]
    _check(0 <= start < M, "grid.start_cell", start, f"a cell index in [0, {M - 1}]")
    _check(0 <= v["k"] <= M, "k", v["k"], f"an integer in [0, M={M}]")
    _check(T >= J, "T", T, f"an integer >= J={J}")
    J_max = v.get("sim.J_max")
    if J_max is not None:
        _check(J_max >= J, "sim.J_max", J_max, f"null or an integer >= J={J}")
    fail_times = list(v["sim.fail_times"])
    _check(
        len(fail_times) <= J, "sim.fail_times", fail_times,
        f"at most J={J} times >= 0 (null: never fails)",
    )  # fmt: skip
    if spec.estimate == "llr":
        try:
            sensing.require(sensor, "cells", "estimate=llr")
        except SensorError as e:
            raise ConfigError("estimate", spec.estimate, f"policy ({e})") from None
    try:  # the first build of sensor and policy: a bad module is refused here
        _check_memory(spec, params, trials, memory_mb)
    except PolicyError as e:
        raise ConfigError("policy", spec.policy, f"{_policies_allowed()} ({e})") from None
    # After the policy is built (a policy that cannot act with the sensor is the first
    # thing wrong): every key's value read by some part of this run.
    check_readers(spec, v, sensor)
    _check_size(spec, params, trials, v.get("sim.max_decisions") or _D.sim.max_decisions)
    _check_motion(spec, params)


# ---------------------------------------------------------------- the Python API's
# arguments: Spec's fields, make_params' numbers and run_cells' call, each refused in
# one ConfigError naming the config key (what `build` checks of a config's values).


def _spec_kind(field: str) -> tuple[type, bool]:
    """(int | float | str | bool, may be None) of a Spec field, read from its annotation."""
    text = str(next(f.type for f in dataclasses.fields(Spec) if f.name == field))
    kinds = {"int": int, "float": float, "str": str, "bool": bool}
    return kinds[text.split("|")[0].strip()], "None" in text


def check_spec(spec: Spec):
    """Each Spec field a config key sets (`schema.spec_fields`) of the type its
    annotation says (an integer is an int, not 12.7, 2.0 or '5', and in the int32
    range; a number finite; a name a non-empty str; a flag a bool; None only where the
    annotation allows it), then by its key's own rule (`check=` in nats_jax/schema.py:
    ranges, choices): ConfigError naming the key and the field, as `build` checks the
    config's values."""
    if not isinstance(spec, Spec):
        raise ConfigError("spec", type(spec).__name__, "a nats_jax.Spec")
    for key, field, target in schema.spec_fields():
        v = getattr(spec, field)
        kind, nullable = _spec_kind(field)
        if v is None and nullable:
            continue
        null = " or None" if nullable else ""
        if kind in (int, float):
            integral = isinstance(v, numbers.Integral) and not isinstance(v, bool)
            ok = _number(v, kind) is not None and (kind is float or integral)
            what = "a finite number"
            if kind is int:  # the int32 range only where it is an int
                what = f"an integer (int){f' in [-{INT_MAX + 1}, {INT_MAX}]' if integral else ''}"
        elif kind is str:
            ok, what = isinstance(v, str) and v != "", "a non-empty name (str)"
        else:
            ok, what = isinstance(v, bool), "true or false (bool)"
        _check(ok, key, v, f"{what}{null} (Spec.{field})")
        rule = schema._field(key)[0].metadata.get("check")
        value = target.back(v) if target is not None and target.back else v
        if rule is not None:
            _check(rule.ok(value), key, v, f"{rule.allowed} (Spec.{field})")
    J_min = spec.J_min  # the runner's own field (sync rounds of padded agents), no key's
    ok = isinstance(J_min, numbers.Integral) and not isinstance(J_min, bool) and J_min >= 0
    _check(ok, "J_min", J_min, "an integer >= 0 (Spec.J_min; 0 means J)")


@functools.cache
def _param_rules() -> tuple[dict, tuple, tuple, tuple, tuple]:
    """make_params' argument -> config key, and which arguments are lists, integers,
    flags and nullable numbers: read from the schema's targets (`schema.param_keys`)."""
    args = _param_args()
    keys = {name: dotted for name, (dotted, _) in args.items()} | {"n_agents": "J"}
    of = lambda kind: tuple(n for n, (_, p) in args.items() if p.dtype == kind)  # noqa: E731
    nullable = tuple(n for n, (d, _) in args.items() if schema.default(d) is None)
    return keys, of("floats"), (*of("int32"), "n_agents"), of("bool"), (*nullable, "n_agents")


def check_param_args(**kw):
    """make_params' arguments of the right kind: numbers (not strings, not bools, not
    lists) for the scalars, integers for k and n_agents, flags for one_sided and llr,
    1-D lists of numbers for band_scale and fail_times. Traced or array values pass
    where their shape is right (they come from a program, not a user's typing)."""
    keys, lists, ints, flags, nullable = _param_rules()
    for name, v in kw.items():
        key = keys[name]
        if v is None and (name in nullable or name == "fail_times"):
            continue
        if isinstance(v, jax.Array) or isinstance(v, np.ndarray):
            want = 1 if name in lists else 0
            _check(v.ndim == want, key, np.asarray(v).tolist() if v.size < 9 else v.shape,
                   "a list of numbers" if want else "one number, not an array")  # fmt: skip
            continue
        if name in flags:
            _check(isinstance(v, bool), key, v, f"true or false (make_params({name}=...))")
        elif name in lists:
            ok = isinstance(v, Sequence) and not isinstance(v, (str, bytes))
            ok = ok and all(
                (x is None and name == "fail_times")
                or (isinstance(x, numbers.Real) and not isinstance(x, bool))
                for x in v
            )
            _check(ok, key, v, "a list of numbers")
        else:
            kind = int if name in ints else float
            ok = _number(v, kind) is not None or (  # inf: the "none" of a nullable number
                name in nullable and kind is float and isinstance(v, numbers.Real)
                and not isinstance(v, bool) and math.isinf(v)
            )  # fmt: skip
            _check(ok, key, v, "an integer" if kind is int else "one finite number")


def check_cells(spec: Spec, params, seeds, trials):
    """run_cells' arguments, before any work (the runner is called by users too): the
    spec (`check_spec`), one Params per seed, each one's numbers by their own rules and
    k within the grid, and trials >= 1 (what `validate` would refuse first; the
    sensor and the policy are checked where the program is built)."""
    check_spec(spec)
    _check(
        isinstance(trials, numbers.Integral) and not isinstance(trials, bool) and trials >= 1,
        "trials", trials, "an integer >= 1",
    )  # fmt: skip
    seeds = list(seeds)
    _check(len(seeds) == len(params), "seed", seeds, f"one seed per cell ({len(params)} params)")
    for seed in seeds:
        _check(_number(seed, int) is not None, "seed", seed, f"an integer in [0, {INT_MAX}]")
    for p in params:
        if not isinstance(p, Params):
            raise ConfigError("params", type(p).__name__, "nats_jax.make_params(...)")
        v = values_of(spec, p)
        check_keys(v)
        _check(0 <= v["k"] <= spec.M, "k", v["k"], f"an integer in [0, M={spec.M}]")


def compose(overrides=()) -> Run:
    """A validated Run (`build`) from the app's overrides (`["k=2", "grid.n1=8", ...]`,
    as on `nats-sim`'s command line) over conf/config.yaml: the public way to compose a
    spec and params (run.spec, run.params). The cell's precision is run.precision: set
    `jax_enable_x64` from it before making arrays for a float64 cell (`nats-sim` does)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    with initialize_config_module("nats_jax.conf", version_base="1.3"):
        cfg = hydra_compose("config", overrides=list(overrides))
    return build(cfg)


def build(cfg: Mapping) -> Run:
    """A validated Run from a (Dict)Config with the keys of conf/config.yaml (keys it
    lacks take the schema's defaults): values of the right types (`read`), each key's
    own rule (`check_keys`), the noise and terrain the keys describe, then `validate`
    (the rules across keys, the sensor's and the policy's)."""
    for dotted in schema.unknown_keys(cfg):
        raise ConfigError(dotted, _get(cfg, dotted, None), unknown_allowed(dotted))
    v = read(cfg)
    check_keys(v)
    n1, n2, J, T = v["grid.n1"], v["grid.n2"], v["J"], v["T"]
    team = _team(v)
    if team is not None:
        _check_team_keys(v, team)
    policy = v["policy.name"]
    _check(isinstance(policy, str) and policy != "", "policy", policy, _policies_allowed())
    samples = v["noise.samples"]
    if samples:
        sigma2, scale = _fitted(samples, v["grid.cell_size"], v["mu_s"])
    else:
        sigma2, scale = _num(cfg, "noise.sigma2"), v["noise.band_scale"]
        _check(scale is not None, "noise.band_scale", scale, "a list of 3 finite numbers > 0")
    terrain = _terrain(cfg, n1, n2, v["grid.cell_size"])
    thresholds = _reporting(cfg, T)
    sensing_kind, sensor_options = _sensing(cfg)
    mode, J_max = v["sim.mode"], v["sim.J_max"]
    # Agent slots: padded to sim.J_max in async mode so that a sweep over J shares one
    # program (sync rounds would pay for the idle slots, so sync is never padded).
    slots = J_max if (J_max is not None and J_max >= J and mode == "async") else J
    direct = {f.field: f.to(v[d]) if f.to else v[d] for d, f in schema.spec_keys()}
    spec = Spec(
        **direct,
        J=slots,
        terrain=terrain,
        sensing=sensing_kind,
        sensor_options=sensor_options,
        team=team,
    )
    if team is not None and slots != J:
        raise ConfigError("sim.J_max", J_max, "null with a team (J follows team.agents)")
    args = {p.arg or p.field: p.of(v[d]) if p.of else v[d] for d, p in schema.param_keys()}
    params = make_params(**{**args, "sigma2": sigma2, "band_scale": scale}, n_agents=J)
    # The config's own values (noise.sigma2 null with fitted noise: the fit's, checked
    # by `_fitted`, replaces it): a sigma2 set beside a samples file is read by nothing.
    validate(spec, params, v, v["trials"], v["sim.memory_mb"])
    return Run(
        spec=spec,
        params=params,
        trials=v["trials"],
        seed=v["seed"],
        k=v["k"],
        J=J,
        memory_mb=v["sim.memory_mb"],
        precision=v["precision"],
        report_T=report_points(cfg, T),
        thresholds=thresholds,
    )


def _check_motion(spec: Spec, params: Params, predict: bool | None = None):
    """model §16: a belief that predicts moving targets runs on running sums, which an
    async run with latency (decisions from the history) does not decide from. predict:
    whether the policy predicts (None: the spec's policy's declaration)."""
    from nats_jax.policies import declared

    if predict is None:
        predict = declared(spec).predict is not None
    if spec.mode == "async" and float(params.latency) > 0 and predict:
        raise ConfigError(
            "sim.latency",
            float(f"{float(params.latency):.6g}"),
            f"0 with policy={spec.policy} in async mode",
        )


def check_static_params(spec: Spec, params: Params, predict: bool):
    """What `validate` refuses of concrete params against the spec's static choices, for
    params handed to a program made already (`simulate.make`'s init, step and run, via
    `checks.against`): a move rate in a static world (`check_readers`), latency in async
    mode with a policy that predicts moving targets (`_check_motion`). The same
    ConfigError as the CLI's."""
    rate = float(f"{float(params.move_rate):.6g}")  # a float32's value as it was typed
    check_readers(spec, {"world.move_rate": rate}, None)
    _check_motion(spec, params, predict)


checks.HOST_CHECKS.append(check_static_params)

TEAM_SENSORS = ("ground", "aerial")  # model §13's sensors of a team's agents


@functools.cache
def team_policies() -> tuple[str, ...]:
    """The built-in policies that read a team's per-agent readings (`Policy.teams`); the
    others would act on the team's static ground table and ignore the team (a user's
    policy built on the sensor, make(spec, sensor), gets the team and is trusted to read
    it)."""
    from nats_jax.policies import available, declared

    return tuple(name for name in available() if declared(Spec(policy=name)).teams)


def _check_team_keys(v, team: TeamSpec):
    """The keys a team sets itself may not say otherwise (they would be stored while the
    team runs with its own): J is the length of team.agents, the team's sensors replace
    `sensing` and their variance scales replace noise.band_scale and fitted noise."""
    n = len(team.kinds)
    name = f"team.kind={v['team.kind']}"
    _check(v["J"] == n, "J", v["J"], f"{n} with {name} (J follows team.agents; set J={n})")
    plain = schema.default("sensing.kind")  # the sensor a team's agents replace
    _check(
        v["sensing.kind"] == plain, "sensing", v["sensing.kind"],
        f"{plain} (the default) with {name}: the team's ground and aerial sensors replace it",
    )  # fmt: skip
    default, scale = list(schema.default("noise.band_scale")), v["noise.band_scale"]
    _check(
        list(scale or default) == default, "noise.band_scale", scale,
        f"{default} (the default) with {name}: the team's sensors have their own variance "
        f"scales (sensing/team.py: ground [1/5, 1, 4, 9], aerial 8)",
    )  # fmt: skip
    _check(
        not v["noise.samples"], "noise.samples", v["noise.samples"],
        f"null with {name}: the team's sensors have their own variance scales",
    )  # fmt: skip


def _team(v) -> TeamSpec | None:
    """The team the team.* keys describe (None: team.kind same), checked: J follows
    team.agents; scales and speeds empty or one per agent, > 0."""
    if v["team.kind"] == "same":
        return None
    kinds = tuple(v["team.agents"])
    _check(
        len(kinds) >= 1 and all(k in TEAM_SENSORS for k in kinds),
        "team.agents", list(kinds),
        f"a non-empty list of {', '.join(TEAM_SENSORS)} (team.kind={v['team.kind']})",
    )  # fmt: skip
    out = {}
    for key in ("scales", "speeds"):
        x = tuple(float(t) for t in v[f"team.{key}"]) or (1.0,) * len(kinds)
        _check(
            len(x) == len(kinds) and all(t > 0 for t in x), f"team.{key}", list(x),
            f"empty (all 1) or {len(kinds)} numbers > 0, one per agent of team.agents",
        )  # fmt: skip
        out[key] = x
    rng = v["team.aerial_range"]
    _check(rng is None or rng >= 1, "team.aerial_range", rng, "null (all cells) or an integer >= 1")
    return TeamSpec(kinds, out["scales"], out["speeds"], rng)


def _check_team(spec: Spec, params: Params, v: Mapping):
    """The rules of model §13's pieces across keys: stealthy targets need a terrain and
    k <= the candidates; a team's readings are not rebuilt from the history (latency
    0; communication off is p_drop = 1)."""
    if spec.targets == "stealthy":
        _check(
            spec.terrain is not None, "world.targets", spec.targets,
            "uniform, or stealthy with a terrain (terrain.kind generated or file)",
        )  # fmt: skip
        n = math.ceil(0.4 * spec.M)
        _check(v["k"] <= n, "k", v["k"], f"an integer in [0, {n}] (stealthy: 40% of M={spec.M})")
    if spec.team is not None:
        from nats_jax.policies import available

        names = team_policies()
        _check(
            spec.policy in names or spec.policy not in available(), "policy",
            spec.policy, f"{', '.join(names)} or a policy module built on the sensor "
            f"with a team ({spec.policy} is not built for a team's per-agent readings)",
        )  # fmt: skip
        plain = schema.default("sensing.kind")  # the sensor a team's agents replace
        _check(
            spec.sensing == plain, "sensing", spec.sensing,
            f"{plain} (the default) with a team: the team's ground and aerial sensors replace it",
        )  # fmt: skip
        for key, value in spec.sensor_options:
            raise ConfigError(
                f"sensing.{key}", value, "no sensing key with a team: its sensors replace sensing"
            )
        _check(
            float(params.latency) == 0 or spec.mode == "sync", "sim.latency",
            float(params.latency), "0 with a team (async; communication off: sim.p_drop=1)",
        )  # fmt: skip


def _check_unused(spec: Spec, v: Mapping):
    """Settings that would run as if unset beyond what reads a key (`check_readers`):
    STAR's risk weight on open ground (the risk is the terrain's visibility, the same
    from every cell without one), a detector threshold at or above the target's signal
    mu_s (every reading reported as 0), a walk of at most 0 steps (the targets never
    move) and a search deeper than its simulations can reach."""
    risk = v.get("reward.risk") or 0.0
    _check(
        risk == 0 or spec.terrain is not None, "reward.risk", risk,
        "0 without a terrain (STAR's risk is the terrain's visibility, the same from every "
        "cell on open ground; set terrain.kind=generated or file)",
    )  # fmt: skip
    tau, mu_s = v.get("noise.detect_threshold"), v["mu_s"]
    _check(
        tau is None or tau < mu_s, "noise.detect_threshold", tau,
        f"null or a number < mu_s={mu_s:g} (readings y <= it are reported as 0: at or "
        f"above mu_s a target reads 0 too)",
    )  # fmt: skip
    steps = v.get("world.max_steps", spec.max_steps)
    _check(
        spec.motion != "walk" or steps >= 1, "world.max_steps", steps,
        "an integer >= 1 with world.motion=walk (at most 0 steps: the targets never move; "
        "world.motion=static is that world)",
    )  # fmt: skip
    sims, depth = (
        v.get("cast.simulations", spec.cast_simulations),
        v.get("cast.depth", spec.cast_depth),
    )
    _check(
        spec.policy not in schema.SEARCH or depth <= sims, "cast.depth", depth,
        f"an integer in [1, cast.simulations={sims}] (each simulation adds one node to "
        f"the tree: no path is longer, and a deeper limit searches as {sims} does)",
    )  # fmt: skip


def _builtin(name: str) -> bool:
    from nats_jax.policies import available

    return name in available()


class Reader(NamedTuple):
    """A part of a run that reads keys (`schema.READ_BY`): whether this run has it, from
    the spec, the keys' values and the sensor, and how to say so (for the refusal)."""

    on: Any  # (spec, values, sensor) -> bool
    says: str  # the condition, e.g. "world.motion=walk"


def _policy_named(*names):
    """A built-in policy's own part; a user's policy module may read anything a policy
    can (its `make` gets the spec and its functions the params)."""
    return lambda spec, v, sensor: spec.policy in names or not _builtin(spec.policy)


_ALWAYS = lambda spec, v, sensor: True  # noqa: E731
READERS = {
    "run": Reader(_ALWAYS, "the runner"),
    "world": Reader(_ALWAYS, "the world"),
    "sensor": Reader(_ALWAYS, "the sensor"),
    "loop": Reader(_ALWAYS, "the event loop"),
    "metrics": Reader(_ALWAYS, "the metrics"),
    "report": Reader(_ALWAYS, "the summary and figures"),
    "aggregate": Reader(_ALWAYS, "the aggregate"),
    "async": Reader(lambda spec, v, sensor: spec.mode == "async", "sim.mode=async"),
    "terrain": Reader(
        lambda spec, v, sensor: spec.terrain is not None,
        "a terrain (terrain.kind generated or file)",
    ),
    "generated terrain": Reader(
        lambda spec, v, sensor: spec.terrain is not None and spec.terrain.kind == "generated",
        "terrain.kind=generated",
    ),
    "file terrain": Reader(
        lambda spec, v, sensor: spec.terrain is not None and spec.terrain.kind == "file",
        "terrain.kind=file",
    ),
    "team": Reader(lambda spec, v, sensor: spec.team is not None, "a team (team.kind not same)"),
    "walk": Reader(lambda spec, v, sensor: spec.motion == "walk", "world.motion=walk (model §16)"),
    "band noise": Reader(
        lambda spec, v, sensor: not v.get("noise.samples"),
        "noise.samples null (a samples file's fit replaces it)",
    ),
    "depth bands": Reader(
        lambda spec, v, sensor: not v.get("noise.samples") and sensor.hints.band_scale,
        "noise.samples null and a sensor whose readings follow the depth bands (not one "
        "band, as sensing=region's)",
    ),
    "objective": Reader(
        lambda spec, v, sensor: v.get("objective.metric") is not None, "objective.metric set"
    ),
    "risk term": Reader(
        lambda spec, v, sensor: (
            _policy_named(*schema.RISKY)(spec, v, sensor)
            or (spec.policy in schema.READ_BY["reward.risk"] and (v.get("reward.risk") or 0) > 0)
        ),
        "STAR's risk term (policy=star, or nats / nats_flat with reward.risk > 0)",
    ),
    "cast travel": Reader(
        lambda spec, v, sensor: (
            _policy_named(*schema.SEARCH)(spec, v, sensor)
            and (v.get("sim.speed") is not None or not _builtin(spec.policy))
        ),
        "policy=cast and sim.speed set (without travel timing a task's duration does not "
        "depend on its distance: the cost cannot price travel)",
    ),
}


def _reader(name: str) -> Reader:
    """`READERS[name]`, or a built-in policy's own part (a name of conf/policy/)."""
    if name in READERS:
        return READERS[name]
    return Reader(_policy_named(name), f"policy={name}")


def _is_default(value, default) -> bool:
    """value equals the key's default (numbers up to the float32 rounding of Params; a
    null of a key whose default is not null is 'not given': conf/noise/fitted.yaml's
    sigma2 and band_scale)."""
    if value is None:
        return True
    if isinstance(value, (str, bool)) or isinstance(default, (str, bool)) or default is None:
        return value == default
    a, b = np.asarray(value, dtype=object), np.asarray(default, dtype=object)
    if a.shape != b.shape:
        return False
    pairs = zip(a.ravel().tolist(), b.ravel().tolist())
    return all(x == y or (x is not None and y is not None and math.isclose(x, y, rel_tol=1e-6))
               for x, y in pairs)  # fmt: skip


def check_readers(spec: Spec, v: Mapping, sensor):
    """Every key's value other than its default is read by some part this run has
    (`schema.READ_BY`, `READERS`): one that none reads would run as if unset and be
    stored as if it took effect. ConfigError for the first such key (in schema order),
    naming what would read it. Keys `v` lacks are skipped (the Python API's values hold
    the Spec's and the Params' keys)."""
    for key, readers in schema.READ_BY.items():
        if key not in v or _is_default(v[key], schema.default(key)):
            continue
        parts = [_reader(name) for name in readers]
        if any(r.on(spec, v, sensor) for r in parts):
            continue
        policies = [n for n in readers if n not in READERS]
        says = [r.says for n, r in zip(readers, parts) if n in READERS]
        if policies:
            says.insert(0, "policy=" + ", ".join(policies))
        value = v[key]
        raise ConfigError(
            key, list(value) if isinstance(value, tuple) else value,
            f"{schema._scalar(schema.default(key))} (the default): nothing in this run reads "
            f"it; read with {' or '.join(says)}",
        )  # fmt: skip


def _check_render(spec: Spec, sensor):
    """What `render=true`'s episode picture needs of the sensor, before any work (it is
    drawn after the simulation, `app._render`): the cells an action senses
    (`Sensor.render`: bool (M,)) and the statistics of a set of readings rebuilt from the
    history (`BeliefModel.gather`), which a team's readings are not."""
    import jax
    import jax.numpy as jnp

    from nats_jax.sensing import History

    no = "false with "
    _check(
        spec.team is None, "render", True,
        f"{no}a team (the episode picture rebuilds the posterior from the history, which a "
        f"team's readings are not rebuilt from)",
    )  # fmt: skip
    name = f"sensor {sensor.name!r}"
    _check(
        callable(sensor.render), "render", True,
        f"{no}{name}: it cannot draw what an action senses (Sensor.render is None)",
    )  # fmt: skip
    T, Q, M = spec.T, sensor.slots, spec.M
    f = jnp.result_type(float)
    hist = History(jnp.zeros(T, jnp.int32), jnp.zeros((T, Q), f), jnp.zeros((T, Q), f))
    try:
        drawn = jax.eval_shape(sensor.render, jnp.int32(0))
        jax.eval_shape(lambda h: sensor.model.gather(h, jnp.ones(T, bool), T), hist)
    except Exception as e:  # what the picture would fail with after the whole run
        text = str(e).strip().splitlines()
        raise ConfigError(
            "render", True, f"{no}{name}: drawing an episode fails ({type(e).__name__}: "
            f"{text[0] if text else ''})",
        ) from None  # fmt: skip
    ok = getattr(drawn, "dtype", None) == jnp.bool_ and getattr(drawn, "shape", None) == (M,)
    _check(ok, "render", True, f"{no}{name}: its render(action) is not a bool array ({M},)")


def _fitted(samples, cell_size: float, mu_s: float):
    """(sigma2, band_scale) of the depth-noise curve fitted to a samples file."""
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
        f"samples whose fitted band variances are finite and > 0 (fitted {band_var} from {path})",
    )
    return noise_model.to_sigma2_band_scale(band_var)


def unknown_allowed(dotted: str) -> str:
    """What to say of an unknown key: the near miss, and where users' own keys go."""
    leaf = dotted.rsplit(".", 1)[-1]
    return (
        f"a key of conf/config.yaml{schema.suggest(dotted)}; users' own keys go under "
        f"{schema.EXTRA}., e.g. +{schema.EXTRA}.{leaf}=..."
    )


def _policies_allowed() -> str:
    from nats_jax.policies import available

    return (
        f"{', '.join(available())}, or an importable module exposing make(spec, sensor) -> Policy"
    )


def report_points(cfg: Mapping, T: int) -> list[int]:
    """The T at which the summary reports recovery: `report_T`, or by default (null)
    T/4, 3T/8, T/2, 3T/4 and T (32, 48, 64, 96, 128 for T = 128)."""
    given = _get(cfg, "report_T")
    if given is not None:
        return [int(t) for t in given]
    return sorted({max(1, round(T * f)) for f in (0.25, 0.375, 0.5, 0.75, 1.0)})


def _sensing(cfg):
    """(module name, options) of the sensor: `sensing.kind` and its own keys beside
    it (checked by the sensor module's `validate`, see `_check_sensor`)."""
    kind = _get(cfg, "sensing.kind")
    _check(isinstance(kind, str) and kind != "", "sensing.kind", kind, _sensors_allowed())
    node = _get(cfg, "sensing", {})
    opts = (
        {k: _plain(v) for k, v in node.items() if k != "kind"} if isinstance(node, Mapping) else {}
    )
    return kind, tuple(sorted(opts.items()))


def _plain(v):
    """A config value as a hashable plain value (lists become tuples)."""
    if isinstance(v, Mapping):
        return tuple(sorted((k, _plain(x)) for k, x in v.items()))
    if isinstance(v, Sequence) and not isinstance(v, (str, bytes)):
        return tuple(_plain(x) for x in v)
    return v


def _sensors_allowed() -> str:
    from nats_jax import sensing

    return (
        f"{', '.join(sensing.BUILTIN)}, or an importable module exposing "
        f"make(spec, grid, visibility=None) -> Sensor"
    )


def _check_sensor(spec: Spec, params: Params):
    """The sensor module's own rules (`validate(spec, params, options)` -> None or
    (key, value, allowed)); a module that cannot be imported is refused in one line."""
    import importlib

    from nats_jax import sensing

    name = sensing.module_name(spec.sensing)
    try:
        module = importlib.import_module(name)
    except Exception as e:
        raise ConfigError(
            "sensing.kind", spec.sensing,
            f"{_sensors_allowed()} (sensor module {name!r} cannot be imported: "
            f"{type(e).__name__}: {e})",
        ) from None  # fmt: skip
    check = getattr(module, "validate", None)
    if not callable(check):
        return
    label = f"sensor module {name!r}: validate(spec, params, options)"
    try:
        bad = check(spec, params, dict(spec.sensor_options))
    except Exception as e:  # the sensor's own code: one line naming it, not a traceback
        text = str(e).strip().splitlines()
        why = f"{label} raised {type(e).__name__}: {text[0] if text else ''}"
        raise ConfigError("sensing.kind", spec.sensing, f"{_sensors_allowed()} ({why})") from None
    ok = bad is None or (
        isinstance(bad, (tuple, list)) and len(bad) == 3 and isinstance(bad[0], str)
        and isinstance(bad[2], str)
    )  # fmt: skip
    if not ok:
        why = f"{label} returned {bad!r:.80}, not None or (key, value, allowed)"
        raise ConfigError("sensing.kind", spec.sensing, f"{_sensors_allowed()} ({why})")
    if bad is not None:
        raise ConfigError(*bad)


def _reporting(cfg, T: int):
    """Keys that change only what is reported or how (their own rules are checked by
    `check_keys`): report_T within [1, T], the aggregate's kind and threshold."""
    if _get(cfg, "report_T") is not None:
        allowed = f"null or a list of integers in [1, T={T}]"
        report = _list(cfg, "report_T", int, allowed)
        outside = [t for t in report if not 1 <= t <= T]
        _check(
            not outside,
            "report_T",
            report,
            f"{allowed} ({', '.join(map(str, outside))} outside; set report_T=null for "
            f"the default points or a list within [1, T={T}])",
        )
    figure = _get(cfg, "figure")
    _check(figure is None or isinstance(figure, bool), "figure", figure, "null, true, false")
    kinds, levels = schema.AGGREGATE_KINDS, schema.THRESHOLDS
    kind = _get(cfg, "aggregate.kind")
    _check(kind in kinds, "aggregate.kind", kind, ", ".join(kinds))
    thr = _num(cfg, "aggregate.threshold")
    _check(thr in levels, "aggregate.threshold", thr, ", ".join(map(str, levels)))
    paired = _get(cfg, "aggregate.paired")
    two = isinstance(paired, Sequence) and not isinstance(paired, str) and len(paired) == 2
    _check(
        paired is None or (two and all(isinstance(p, str) for p in paired)),
        "aggregate.paired",
        paired,
        "null or two policy names [a, b]",
    )
    metric, at = _get(cfg, "objective.metric"), _get(cfg, "objective.at")
    if metric == "full_recovery":
        _check(at is not None and float(at) == int(at) and 1 <= at <= T, "objective.at", at,
               f"an integer T in [1, T={T}] with objective.metric=full_recovery")  # fmt: skip
    elif metric == "found_by_budget":
        _check(at is not None and at >= 0, "objective.at", at,
               "a travel budget in metres >= 0 with objective.metric=found_by_budget")  # fmt: skip
    return list(_list(cfg, "thresholds", float, "a list of numbers in (0, 1)"))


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
    # time, exposure (float) and travel (float per agent).
    host_mb = 2 * trials * spec.T * (1 + 3 * 4 + (3 + spec.J) * isz) / 2**20
    machine_mb = available_mb()
    _check(
        host_mb <= machine_mb,
        "trials",
        trials,
        f"a number whose records fit in this machine's {machine_mb:,.0f} MB of free memory "
        f"(these need about {host_mb:,.0f} MB at T={spec.T}, J={spec.J})",
    )


def available_mb() -> float:
    """The memory this process can have without swapping (MemAvailable of
    /proc/meminfo; the total where that cannot be read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**20


PAPER_RATE = 150_000  # decisions/s of the paper cell on 2 CPU cores (docs/performance.md)


def _check_size(spec: Spec, params: Params, trials: int, max_decisions: float):
    """A cell of more work than sim.max_decisions decisions of the paper cell (trials x T
    decisions, each weighed by `runner.work_per_decision`: the grid, EM iterations,
    CAST's simulations, the walk's sub-steps) is refused before any work, with an
    estimate of its time (a lower bound: the paper cell's rate)."""
    from nats_jax.runner import work_per_decision

    n = trials * spec.T
    factors = work_per_decision(spec, params)
    work = float(np.prod(list(factors.values())))
    if n * work <= max_decisions:
        return
    seconds = n * work / PAPER_RATE
    took = f"{seconds / 3600:,.1f} hours" if seconds >= 3600 else f"{seconds / 60:,.0f} minutes"
    each = f"{work:,.0f}" if work >= 100 else f"{work:.3g}"
    if n > max_decisions or work < 2:
        key, value = ("T", spec.T) if spec.T >= trials else ("trials", trials)
    else:  # the decisions alone would fit: name the size that makes each one costly
        key = max(factors, key=factors.get)
        field = dict(schema.spec_keys()).get(key)  # a user's policy may name another key
        value = getattr(spec, field.field) if field is not None else work
    raise ConfigError(
        key, value,
        f"a cell of at most sim.max_decisions={max_decisions:g} decisions of the paper "
        f"cell's work (trials x T = {n:.3g} decisions of {each} each here: at least "
        f"about {took} at the paper cell's {PAPER_RATE:,} decisions/s on 2 cores); raise "
        f"sim.max_decisions to run it",
    )  # fmt: skip


def _visibility(terrain: TerrainSpec | None):
    """The visibility matrix of a terrain (None: open ground)."""
    if terrain is None:
        return None
    from nats_jax.terrain import for_spec

    return for_spec(terrain)[1]


def _terrain(cfg, n1: int, n2: int, cell_size: float) -> TerrainSpec | None:
    """The terrain the keys describe (their own rules are `check_keys`'s): the fine
    pixel divides the cell, a file is a readable height map of the grid's size."""
    kind = _get(cfg, "terrain.kind")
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
    frac = _num(cfg, "terrain.visible_fraction")
    relief = _num(cfg, "terrain.relief_m")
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
    """(distances, confidences, fitted curve) of a samples file (model §7), fitted once
    per process for all jobs and for the plot."""
    from nats_jax import noise_model

    d, c = noise_model.load_samples(path, mu_s)
    return d, c, noise_model.fit(d, c, mu_s)[0]


def fitted_band_variances(path: str, cell_size: float, mu_s: float) -> tuple[float, ...]:
    """Band variances from the depth-noise curve fitted to a samples file."""
    from nats_jax import noise_model

    params = fitted_noise(path, mu_s)[2]
    return tuple(float(v) for v in noise_model.band_variances(params, cell_size))


def make_params(*, n_agents=None, **kwargs) -> Params:
    """Traced parameters as arrays of the current default float dtype (set x64 first).

    One keyword per traced config key (`schema.param_keys`: k, mu_s, sigma2, band_scale,
    a, b, gamma0, alpha, radius, jitter, latency, p_drop, sense_time, speed, fail_rate,
    fail_times, detect_threshold, risk, budget, one_sided, llr), each defaulting to the
    schema's (the paper's cell) and converted as the schema says: speed None means travel
    takes no time; radius None means every action is a candidate; fail_times lists
    agents 0, 1, ...'s failure times (None or inf: never); one_sided and llr are read
    only by a program whose spec leaves them to the cell (Spec). n_agents None means
    every one of the spec's J agent slots takes part."""
    f = jnp.result_type(float)
    known = _param_args()
    for name in kwargs:
        if name not in known:
            raise TypeError(f"make_params() got an unexpected keyword argument {name!r}")
    check_param_args(**kwargs, n_agents=n_agents)
    fields = {}
    for name, (dotted, p) in known.items():
        v = kwargs[name] if name in kwargs else _arg_default(dotted, p)
        fields[p.field] = _as_array(p.to(v) if p.to else v, p.dtype, f)
    fields["n_agents"] = jnp.asarray(2**30 if n_agents is None else n_agents, jnp.int32)
    fields["policy"] = jnp.asarray(0, jnp.int32)  # set by a sweep's batching (batch.plan)
    return Params(**fields)


@functools.cache
def _param_args() -> dict:
    """make_params's keyword -> (dotted key, schema.Param)."""
    return {p.arg or p.field: (dotted, p) for dotted, p in schema.param_keys()}


def _arg_default(dotted: str, p: schema.Param):
    d = schema.default(dotted)
    return p.of(d) if p.of else d


def _as_array(v, dtype: str, f):
    if dtype == "int32":
        return jnp.asarray(v, jnp.int32)
    if dtype == "bool":
        return jnp.asarray(bool(v))
    if dtype == "floats":
        return jnp.asarray(np.asarray(v, dtype=float).reshape(-1), f)
    return jnp.asarray(v, f)
