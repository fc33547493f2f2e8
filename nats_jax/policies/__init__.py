"""Policies. A built-in policy is one module here plus one config file in conf/policy/.

Module `nats_jax.policies.<name>` exposes `make(spec, grid, visibility=None) -> Policy`.
Any other importable module that exposes the same `make` is an external policy:
`policy.name=<dotted.module>` (or `policy=<dotted.module>`) runs it.
"""

from __future__ import annotations

import importlib
from importlib import resources

from nats_jax.types import Policy, Spec
from nats_jax.world import ActionTable, Grid

REGION = ("nats", "rnd", "point", "ig")  # built-ins with a region sensing variant (DESIGN 11)


class PolicyError(ValueError):
    """A policy name that names no built-in and no module with a valid `make`."""


def available() -> list[str]:
    """Policy names that have a config file in the `policy` config group."""
    files = resources.files("nats_jax.conf.policy").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".yaml"))


def module_name(name: str) -> str:
    """The module of policy `name`: a built-in's, or `name` itself (an external one)."""
    return f"nats_jax.policies.{name}" if name in available() else name


def make_policy(spec: Spec, grid: Grid, visibility=None) -> Policy:
    """`make(spec, grid, visibility)` of the module of `spec.policy`; PolicyError (one
    line naming the module) when it cannot be imported, has no `make`, or its `make`
    returns something that is not a Policy."""
    name = module_name(spec.policy)
    if spec.sensing == "region" and spec.policy in available() and spec.policy not in REGION:
        raise PolicyError(
            f"policy {spec.policy!r} has no region sensing variant (sensing=region runs "
            f"{', '.join(REGION)} and external policies)"
        )
    try:
        module = importlib.import_module(name)
    except Exception as e:  # an import error inside the module is the module's fault too
        raise PolicyError(
            f"policy module {name!r} cannot be imported ({type(e).__name__}: {e})"
        ) from None
    make = getattr(module, "make", None)
    if not callable(make):
        raise PolicyError(
            f"policy module {name!r} has no function make(spec, grid, visibility=None) -> Policy"
        )
    try:
        pol = make(spec, grid, visibility)
    except Exception as e:  # the policy's own code: one line naming it, not a traceback
        text = str(e).strip().splitlines()
        raise PolicyError(
            f"policy module {name!r}: make(spec, grid, visibility) raised "
            f"{type(e).__name__}: {text[0] if text else ''}"
        ) from None
    if not (
        isinstance(pol, Policy)
        and isinstance(pol.table, ActionTable)
        and all(callable(f) for f in pol[1:])
    ):
        raise PolicyError(
            f"policy module {name!r}: make(spec, grid, visibility) returned "
            f"{type(pol).__name__}, not a nats_jax.types.Policy (build one "
            f"with nats_jax.types.policy(...))"
        )
    from nats_jax import checks

    return checks.guard(pol, name, spec.M)  # one line where its functions misbehave
