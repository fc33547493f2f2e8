"""Policies. A policy is one module here plus one config file in conf/policy/.

Module `nats_jax.policies.<name>` exposes `make(spec, grid, visibility=None) -> Policy`.
"""

from __future__ import annotations

import importlib
from importlib import resources

from nats_jax.types import Policy, Spec
from nats_jax.world import Grid


def available() -> list[str]:
    """Policy names that have a config file in the `policy` config group."""
    files = resources.files("nats_jax.conf.policy").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".yaml"))


def make_policy(spec: Spec, grid: Grid, visibility=None) -> Policy:
    return importlib.import_module(f"nats_jax.policies.{spec.policy}").make(spec, grid, visibility)
