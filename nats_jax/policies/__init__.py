"""Policies. A built-in policy is one module here plus one config file in conf/policy/.

Module `nats_jax.policies.<name>` exposes `make(spec, sensor) -> Policy`: it is built on
the sensor it acts with (`nats_jax.sensing`), so one module serves every sensor. Any
other importable module that exposes a `make` is an external policy:
`policy.name=<dotted.module>` (or `policy=<dotted.module>`) runs it; the older form
`make(spec, grid, visibility=None)` over one-hot views keeps working (`attach`).
A policy whose belief reads per-cell sums declares it (`NEEDS = "cells"` in its module,
`Policy.needs`: BinTS, RSI), and `sensing.require` refuses it with any other sensor, in
one line.
"""

from __future__ import annotations

import inspect
from importlib import resources

from nats_jax import sensing
from nats_jax.checks import PolicyError, guard, module_make
from nats_jax.types import Policy, Spec
from nats_jax.world import ActionTable, Grid


def available() -> list[str]:
    """Policy names that have a config file in the `policy` config group."""
    files = resources.files("nats_jax.conf.policy").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".yaml"))


def module_name(name: str) -> str:
    """The module of policy `name`: a built-in's, or `name` itself (an external one)."""
    return f"nats_jax.policies.{name}" if name in available() else name


def _takes_sensor(make) -> bool:
    """make(spec, sensor, ...) rather than the older make(spec, grid, visibility=None)."""
    try:
        params = list(inspect.signature(make).parameters)
    except (TypeError, ValueError):
        return False
    return len(params) >= 2 and params[1] == "sensor"


def make_policy(spec: Spec, grid: Grid, visibility=None, sensor=None) -> Policy:
    """The policy of `spec.policy` built on `sensor` (default: the spec's,
    `sensing.load`); PolicyError (one line naming the module) when it cannot be
    imported, has no `make`, its `make` returns something that is not a Policy, or it
    cannot act with the sensor (`attach`)."""
    name = module_name(spec.policy)
    module, make = module_make(name, "policy", PolicyError, "make(spec, sensor) -> Policy")
    if sensor is None:
        sensor = sensing.load(spec, grid, visibility)
    _require(sensor, getattr(module, "NEEDS", None), spec)
    takes = _takes_sensor(make)
    try:
        pol = make(spec, sensor) if takes else make(spec, grid, visibility)
    except Exception as e:  # the policy's own code: one line naming it, not a traceback
        text = str(e).strip().splitlines()
        args = "spec, sensor" if takes else "spec, grid, visibility"
        raise PolicyError(
            f"policy module {name!r}: make({args}) raised "
            f"{type(e).__name__}: {text[0] if text else ''}"
        ) from None
    if not (
        isinstance(pol, Policy)
        and isinstance(pol.table, ActionTable)
        and all(callable(f) for f in pol[1:5])
    ):
        raise PolicyError(
            f"policy module {name!r}: make(spec, sensor) returned "
            f"{type(pol).__name__}, not a nats_jax.types.Policy (build one "
            f"with nats_jax.types.policy(...))"
        )
    # one line where its functions misbehave
    return guard(attach(pol, spec, grid, visibility, sensor), name, spec.M)


def attach(pol: Policy, spec: Spec, grid: Grid, visibility=None, sensor=None) -> Policy:
    """`pol` with the sensor it acts with: its own, or the spec's (`sensor`, else
    `sensing.load`) rebuilt on the policy's table where the policy made its own table of
    one-hot views (the older `make(spec, grid, visibility)`). The one place a policy's
    declared statistics (`Policy.needs`) meet the sensor's: PolicyError on a mismatch."""
    if pol.sensor is None:
        sensor = sensor if sensor is not None else sensing.load(spec, grid, visibility)
        if pol.table is not sensor.table:
            if sensor.on_table is None:
                raise PolicyError(
                    f"policy {spec.policy!r} builds its own action table; sensor "
                    f"{sensor.name!r} needs a policy built on it, make(spec, sensor)"
                )
            sensor = sensor.on_table(pol.table)
        pol = pol._replace(sensor=sensor)
    _require(pol.sensor, pol.needs, spec)
    return pol


def _require(sensor, needs, spec: Spec):
    try:
        sensing.require(sensor, needs, f"policy {spec.policy!r}")
    except sensing.SensorError as e:
        raise PolicyError(str(e)) from None
