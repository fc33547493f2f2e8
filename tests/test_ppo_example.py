"""examples/ppo_search.py (the `rl` extra): a few jitted PPO updates on a small cell give
a finite loss and move the parameters; the saved parameters load as a user policy whose
closed-loop decisions are valid actions."""

import dataclasses
import os
import sys

import jax
import numpy as np
import pytest

from nats_jax.config import make_params
from nats_jax.env import make_env
from nats_jax.types import Spec

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLES = os.path.join(HERE, "..", "examples")


@pytest.mark.slow  # about 25 s on 2 cores: the jitted update's compile dominates
def test_ppo_trains_and_loads_as_a_policy(tmp_path, monkeypatch):
    pytest.importorskip("flax", reason="extra: nats_jax[rl]")
    pytest.importorskip("optax", reason="extra: nats_jax[rl]")
    monkeypatch.syspath_prepend(EXAMPLES)
    import ppo_search

    import nats_jax

    spec = Spec(n1=4, n2=4, J=2, T=6, policy="rnd")
    params = make_params(k=1)
    env = make_env(spec, params)
    init, update = ppo_search.make_train(
        env, params, ppo_search.Config(envs=4, epochs=1, minibatches=2)
    )
    runner = init(jax.random.PRNGKey(0))
    theta0 = runner[0]
    for _ in range(3):
        runner, m = update(runner)
        assert all(np.isfinite(float(v)) for v in m.values()), m
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a - b)).max()), runner[0], theta0)
    assert max(jax.tree.leaves(moved)) > 1e-4  # every update changes the network

    path = tmp_path / "theta.msgpack"
    path.write_bytes(ppo_search.serialization.to_bytes(runner[0]))
    monkeypatch.setenv("PPO_SEARCH_PARAMS", str(path))
    sys.modules.pop("ppo_search", None)
    loop = nats_jax.make(dataclasses.replace(spec, policy="ppo_search"), params)
    _, rec = jax.jit(loop.rollout)(jax.random.PRNGKey(3), params)
    valid = np.asarray(loop.sensor.table.any_valid)
    actions = np.asarray(rec.action)
    assert actions.shape == (spec.T,) and valid[actions].all()
