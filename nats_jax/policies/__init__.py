"""Policies. A built-in policy is one module here plus one config file in conf/policy/.

Module `nats_jax.policies.<name>` exposes `make(spec, sensor) -> Policy`: it is built on
the sensor it acts with (`nats_jax.sensing`), so one module serves every sensor. Any
other importable module that exposes a `make` is an external policy:
`policy.name=<dotted.module>` (or `policy=<dotted.module>`) runs it.
What a policy needs and how it shows are fields of the Policy its `make` returns,
declared there once (`needs`, `clip`, `static_noise_model`, `teams`, `label`, `color`; see
`nats_jax.types.Policy`): a policy whose belief reads per-cell sums says
`needs="cells"` (BinTS, RSI, nats_exact) and `check_needs` refuses it with any
other sensor, in one line. Code that has no cell's policy at hand (the figures, a
sweep's batching) reads them from `declared`.

A run's policy comes from `build`: the spec's sensor loaded once (`sensing.load`), the
policy built on it (`make_policy(spec, sensor)`), its needs checked once; the loop reads
the sensor from the policy (`Policy.sensor`).
"""

from __future__ import annotations

import dataclasses
import functools
from importlib import resources

import jax
import jax.numpy as jnp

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


def build(spec: Spec, grid: Grid, visibility=None, policy: Policy | None = None) -> Policy:
    """The policy a run acts with, on the sensor it acts with (the Policy's `sensor`):
    `spec.policy`'s built on the spec's sensor, loaded once (`sensing.load`,
    `make_policy`), or `policy` (a user's, handed to `simulate.make`) with its own
    sensor, or the spec's where it has none (`attach`). What the run reads of the
    sensor's statistics is checked once (`check_needs`)."""
    if policy is not None and policy.sensor is not None:
        check_needs(policy, spec)
        return policy
    sensor = sensing.load(spec, grid, visibility)
    if policy is None:
        return make_policy(spec, sensor)
    pol = attach(policy, spec, sensor)
    check_needs(pol, spec)
    return pol


def make_policy(spec: Spec, sensor: sensing.Sensor) -> Policy:
    """The policy of `spec.policy` built on `sensor` (`sensing.load`'s); PolicyError (one
    line naming the module) when it cannot be imported, has no `make`, its `make`
    returns something that is not a Policy, or it cannot act with the sensor (`attach`,
    `check_needs`)."""
    if isinstance(spec.policy, tuple):
        return switch(spec, sensor)
    name = module_name(spec.policy)
    _, make = module_make(name, "policy", PolicyError, "make(spec, sensor) -> Policy")
    try:
        pol = make(spec, sensor)
    except sensing.SensorError as e:  # the policy refuses the sensor, in its own words
        raise PolicyError(str(e)) from None
    except Exception as e:  # the policy's own code: one line naming it, not a traceback
        text = str(e).strip().splitlines()
        raise PolicyError(
            f"policy module {name!r}: make(spec, sensor) raised "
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
    pol = attach(pol, spec, sensor)
    check_needs(pol, spec)
    return guard(pol, name, spec.M)  # one line where its functions misbehave


def joins(pol: Policy) -> bool:
    """`pol` can share one program with other policies (`switch`): its belief is its
    sensor's posterior (the one the loop pools and scores), with no clip evidence
    (`Policy.clip`), no prediction of moving targets and no static noise model."""
    belief = getattr(pol.belief, "__wrapped__", pol.belief)
    return (
        belief is pol.sensor.model.posterior
        and not pol.clip
        and pol.predict is None
        and not pol.static_noise_model
    )


def switch(spec: Spec, sensor: sensing.Sensor) -> Policy:
    """One Policy for the policies named by the tuple `spec.policy`, built on one sensor:
    each cell's `Params.policy` (an index into the tuple, unbatched: one branch runs,
    `jax.lax.switch`) picks the decision, the declared support and the belief's band
    variances of its member; the belief is their common one (`joins`). A sweep over
    built-in policies then compiles one program (`batch.plan`) and each cell's arrays
    are the ones its policy's own program gives. PolicyError where a member cannot share
    (`joins`) or acts on another table."""
    members = [make_policy(dataclasses.replace(spec, policy=name), sensor) for name in spec.policy]
    for name, m in zip(spec.policy, members):
        if not joins(m) or m.sensor is not sensor:
            raise PolicyError(
                f"policy {name!r} cannot share a program with {', '.join(spec.policy)}: "
                f"its belief is not the sensor's posterior alone, or it acts on a table of "
                f"its own (nats_jax.policies.joinable)"
            )

    def decide(key, view, params, belief=None):
        branches = [lambda *a, m=m: jnp.asarray(m.decide(*a), jnp.int32) for m in members]
        return jax.lax.switch(params.policy, branches, key, view, params, belief)

    def estimate(s1, s2, params, belief=None):
        branches = [lambda *a, m=m: jnp.asarray(m.estimate(*a), bool) for m in members]
        return jax.lax.switch(params.policy, branches, s1, s2, params, belief)

    def belief_var(params):
        dtype = jnp.result_type(float)
        branches = [lambda p, m=m: jnp.asarray(m.belief_var(p), dtype) for m in members]
        return jax.lax.switch(params.policy, branches, params)

    sized = [m.sizes for m in members if m.sizes is not None]

    def sizes(spec_, stats_bytes, row_bytes):  # the largest member's
        return max((f(spec_, stats_bytes, row_bytes) for f in sized), key=lambda s: (s[2], s[1]))

    needs = {m.needs for m in members} - {None}
    return Policy(
        table=sensor.table,
        belief=members[0].belief,
        decide=decide,
        estimate=estimate,
        belief_var=belief_var,
        sensor=sensor,
        needs=needs.pop() if len(needs) == 1 else None,
        teams=all(m.teams for m in members),
        sizes=sizes if sized else None,
    )


def attach(pol: Policy, spec: Spec, sensor: sensing.Sensor) -> Policy:
    """`pol` with the sensor it acts with: its own, or `sensor` rebuilt on the policy's
    table where the policy made its own table of one-hot views (a Policy made without a
    sensor); PolicyError where `sensor` cannot be."""
    if pol.sensor is not None:
        return pol
    if pol.table is not sensor.table:
        if sensor.on_table is None:
            raise PolicyError(
                f"policy {spec.policy!r} builds its own action table; sensor "
                f"{sensor.name!r} needs a policy built on it, make(spec, sensor)"
            )
        sensor = sensor.on_table(pol.table)
    return pol._replace(sensor=sensor)


def check_needs(pol: Policy, spec: Spec):
    """The one check of what a run reads of the sensor's statistics against what the
    sensor keeps (`sensing.require`): the policy's declared family (`Policy.needs`;
    per-cell sums for a belief that reads the clip evidence, `Policy.clip`) is refused
    with PolicyError, the llr estimate's (per-cell sums, `spec.estimate` "llr" or None,
    both) with SensorError, each in one line."""
    needs = pol.needs if pol.needs is not None or not pol.clip else "cells"
    try:
        sensing.require(pol.sensor, needs, f"policy {spec.policy!r}")
    except sensing.SensorError as e:
        raise PolicyError(str(e)) from None
    if spec.estimate != "policy":
        sensing.require(pol.sensor, "cells", "estimate=llr")


def declared(spec: Spec) -> Policy:
    """The policy of `spec` (`make_policy` on the spec's sensor, on its own grid and
    terrain), built once per spec, for what it declares of itself (`Policy.needs`,
    `clip`, `static_noise_model`, `teams`, `label`, `color`) where no cell's policy is at
    hand: a sweep's batching (`batch.plan`, before any program is built), the team check
    and the figures (on `Spec(policy=name)`). Building one is cheap (the sensor's tables
    and the policy's closures, no compile), so the declarations live only on the Policy,
    beside the code they describe, and are read nowhere else. PolicyError / SensorError
    as make_policy."""
    return _built(spec)[1]


def joinable(spec: Spec) -> bool:
    """`spec`'s policy can share a program with others on the same spec (`joins`, and it
    acts on the spec's sensor itself, not a table of its own such as point's): read by a
    sweep's batching (`batch.plan`)."""
    sensor, pol = _built(spec)
    return joins(pol) and pol.sensor is sensor


@functools.lru_cache(maxsize=64)
def _built(spec: Spec) -> tuple[sensing.Sensor, Policy]:
    """(the spec's sensor on its own grid and terrain, `sensing.load`; the spec's policy
    built on it), once per spec."""
    from nats_jax.world import make_grid

    visibility = None
    if spec.terrain is not None:
        from nats_jax.terrain import for_spec

        visibility = for_spec(spec.terrain)[1]
    grid = make_grid(spec.n1, spec.n2, spec.cell_size)
    sensor = sensing.load(spec, grid, visibility)
    return sensor, make_policy(spec, sensor)
