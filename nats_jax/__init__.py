"""nats_jax: JAX-accelerated batch simulator for multi-agent active search.

The functional API (imported lazily, so that `nats-sim` starts before JAX does):

    env = nats_jax.make(spec, params)      # Env of pure functions: init, step, run,
    state, rec = env.rollout(key, params)  # finish, rollout (nats_jax.simulate)
"""

__version__ = "0.1.0"

_API = {"make": "simulate", "Env": "simulate", "trial_keys": "simulate", "Spec": "types",
        "Params": "types", "Policy": "types", "policy": "types", "make_params": "config",
        "run_cell": "runner", "run_cells": "runner"}


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(f"nats_jax.{_API[name]}"), name)
    raise AttributeError(f"module 'nats_jax' has no attribute {name!r}")
