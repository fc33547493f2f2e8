"""nats_jax: JAX-accelerated batch simulator for multi-agent active search.

The functional API (imported lazily, so that `nats-sim` starts before JAX does):

    env = nats_jax.make(spec, params)      # Env of pure functions: init, step, run,
    state, rec = env.rollout(key, params)  # finish, rollout (nats_jax.simulate)

    env = nats_jax.make_env(spec, params)  # the open loop (nats_jax.env): reset / step
    obs, state = env.reset(key, params)    # / step_env, records; nats_jax.env.as_gymnax,
                                           # nats_jax.env.as_jaxmarl: the adapters
    run = nats_jax.compose(["k=2", "J=3"])  # a validated spec and params from the app's
                                           # overrides (run.spec, run.params)

Importing it changes no environment variable; `nats_jax.use_host_devices()` (called by
the CLI and the benchmark) shards trials over one CPU host device per core.
"""

import os


def use_host_devices() -> None:
    """One XLA CPU host device per core (at most 8), unless XLA_FLAGS already says how
    many: the trial axis is then sharded over them (nats_jax.programs). Measured on the
    2-core machine, 2 host devices ran the paper cell at 147-160k decisions/s against
    83-109k for one (XLA CPU's own threading of one device's program uses the second
    core poorly). It sets XLA_FLAGS, so it must run before JAX starts its CPU backend
    (if that has already happened, it has no effect). `import nats_jax` does not call
    it: `nats-sim`, its launchers' jobs and `python -m nats_jax.bench` do; API users call
    it first thing for the same speed."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = min(
            len(os.sched_getaffinity(0))
            if hasattr(os, "sched_getaffinity")
            else os.cpu_count() or 1,
            8,
        )
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


__version__ = "0.1.0"

_API = {
    "make": "api",
    "make_env": "api",
    "SearchEnv": "env",
    "Env": "simulate",
    "validate": "config",
    "build": "config",
    "trial_keys": "simulate",
    "Spec": "types",
    "Params": "types",
    "Policy": "types",
    "policy": "types",
    "make_params": "api",
    "compose": "config",
    "run_cell": "api",
    "run_cells": "api",
}


_MODULES = ("env",)  # submodules `nats_jax.<name>` reaches without importing them first


def __getattr__(name):
    import importlib

    if name in _API:
        return getattr(importlib.import_module(f"nats_jax.{_API[name]}"), name)
    if name in _MODULES:
        return importlib.import_module(f"nats_jax.{name}")
    raise AttributeError(f"module 'nats_jax' has no attribute {name!r}")
