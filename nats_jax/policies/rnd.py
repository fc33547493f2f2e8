"""Rnd: uniform over the valid field-of-view actions (model §5).

Validity is static, so the valid action indices are listed once and each decision
draws one uniform integer index into that list (`jax.random.randint`, whose modulo
bias is negligible): uniform over the valid actions at the cost of one random draw
per decision. (A masked argmax of A = 4M uniforms is equally uniform but drawing
them dominated the step: about 3x slower on the default cell on CPU.)
The data never enter the decision. SBL belief and estimate, depth-aware
band variances (the weights 1/s of the statistics only matter for the estimate).
A team (model §13): the first maximum of a uniform per action over the deciding
agent's valid actions (they depend on its kind and position).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import reward, sbl
from nats_jax.sensing import Sensor, team
from nats_jax.types import Params, Policy, Spec, View, policy


def make(spec: Spec, sensor: Sensor) -> Policy:
    model = sensor.model
    valid = np.flatnonzero(sensor.table.any_valid)
    # A table without valid actions is rejected at config validation; keep shapes legal.
    choices = jnp.asarray((valid if valid.size else np.zeros(1)).astype(np.int32))

    def decide(key, view: View, post, params: Params):
        if sensor.team is not None:  # the agent's own valid actions (model §13)
            ok = jnp.any(team.agent_reads(sensor.team, view, params)[2], axis=-1)
            u = jax.random.uniform(key, ok.shape)
            return reward.argmax_first(jnp.where(ok, u, -1.0))
        return choices[jax.random.randint(key, (), 0, choices.shape[0])]

    def estimate(post, params: Params):
        return sbl.support_estimate(model.mean(post))

    return policy(
        sensor.table, model.posterior, decide, estimate, sensor.belief_var, sensor=sensor,
        label="Rnd", color="tab:green", teams=True,
    )  # fmt: skip
