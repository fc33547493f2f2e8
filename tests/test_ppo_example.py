"""examples/ppo_search.py (the `rl` extra): a few jitted PPO updates on a small cell give
a finite loss and move the parameters; the saved parameters load as a user policy whose
closed-loop decisions are valid actions; the loader refuses parameters that are not
finite, a grid outside the training grids (unless asked) or another network."""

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
        runner, m = update(runner, 1e-3)
        assert all(np.isfinite(float(v)) for v in m.values()), m
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a - b)).max()), runner[0], theta0)
    assert max(jax.tree.leaves(moved)) > 1e-4  # every update changes the network

    path = tmp_path / "theta.msgpack"
    ppo_search.save(str(path), runner[0], cells=[(4, 2, 6)])
    monkeypatch.setenv("PPO_SEARCH_PARAMS", str(path))
    sys.modules.pop("ppo_search", None)
    loop = nats_jax.make(dataclasses.replace(spec, policy="ppo_search"), params)
    _, rec = jax.jit(loop.rollout)(jax.random.PRNGKey(3), params)
    valid = np.asarray(loop.sensor.table.any_valid)
    actions = np.asarray(rec.action)
    assert actions.shape == (spec.T,) and valid[actions].all()


SHIPPED = os.path.join(EXAMPLES, "ppo_search_params.msgpack")  # trained on 8 x 8 to 12 x 12


@pytest.fixture
def ppo(monkeypatch):
    """make(spec, path): `nats_jax.make` of the ppo_search policy loading `path`."""
    pytest.importorskip("flax", reason="extra: nats_jax[rl]")
    monkeypatch.syspath_prepend(EXAMPLES)
    import ppo_search

    import nats_jax

    def make(spec, path):
        monkeypatch.setenv("PPO_SEARCH_PARAMS", str(path))
        return nats_jax.make(dataclasses.replace(spec, policy="ppo_search"), make_params(k=2))

    make.module = ppo_search
    return make


def refusal(ppo, spec, path) -> str:
    """nats_jax.make's refusal (as nats-sim's config validation gives it), one line."""
    from nats_jax.schema import ConfigError

    with pytest.raises(ConfigError) as e:
        ppo(spec, path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)
    return str(e.value)


SPEC8 = Spec(n1=8, n2=8, J=2, T=40, policy="rnd")


def test_nan_parameters_refused(ppo, tmp_path):
    """The shipped parameters with one NaN: every decision was action 0 and recovery 0,
    exit 0. Now refused in one line naming the parameter."""
    from flax import serialization

    saved = serialization.msgpack_restore(open(SHIPPED, "rb").read())
    assert sorted({c[0] for c in saved["cells"]}) == [8, 10, 12]
    kernel = np.array(saved["theta"]["params"]["Dense_3"]["kernel"])
    kernel[3, 0] = np.nan
    saved["theta"]["params"]["Dense_3"]["kernel"] = kernel
    path = tmp_path / "nan.msgpack"
    path.write_bytes(serialization.msgpack_serialize(saved))
    why = refusal(ppo, SPEC8, path)
    assert "['params']['Dense_3']['kernel'] holds 1 values that are not finite" in why


def test_parameters_of_another_grid_or_network_refused(ppo, tmp_path, monkeypatch):
    """The network reads any grid (its weights are per cell), so parameters ran on a
    grid far from their training grids without a word; now refused there unless
    PPO_SEARCH_ANY_GRID=1 asks for it; a file without its training cells, or of another
    network, refused alike."""
    why = refusal(ppo, dataclasses.replace(SPEC8, n1=6, n2=6), SHIPPED)
    assert "trained on square grids of side 8 to 12, not this run's 6 x 6" in why
    monkeypatch.setenv("PPO_SEARCH_ANY_GRID", "1")
    assert ppo(dataclasses.replace(SPEC8, n1=6, n2=6), SHIPPED).spec.n1 == 6
    monkeypatch.delenv("PPO_SEARCH_ANY_GRID")
    from flax import serialization

    theta = serialization.msgpack_restore(open(SHIPPED, "rb").read())["theta"]
    bare = tmp_path / "bare.msgpack"
    bare.write_bytes(serialization.msgpack_serialize(theta))  # as saved before `save`
    assert "no training cells recorded" in refusal(ppo, SPEC8, bare)
    del theta["params"]["Dense_5"]
    other = tmp_path / "other.msgpack"
    saved = {"cells": [[8, 2, 40]], "k": [1, 4], "theta": theta}
    other.write_bytes(serialization.msgpack_serialize(saved))
    assert "another network" in refusal(ppo, SPEC8, other)


def test_shipped_parameters_load_unchanged(ppo):
    """The shipped file loads on its own grid, the weights as trained (finite)."""
    loop = ppo(SPEC8, SHIPPED)
    assert loop.spec.policy == "ppo_search"
