"""Rnd: uniform over the deciding agent's valid actions (model §5).

The draw is the sensor's (`Sensor.uniform_action`): where every agent has the table's
actions, their validity is static, so the valid action indices are listed once and
each decision draws one uniform integer index into that list (`jax.random.randint`,
whose modulo bias is negligible), one random draw per decision (a masked argmax of
A = 4M uniforms is equally uniform but drawing them dominated the step: about 3x
slower on the default cell on CPU); where the candidates depend on the agent and its
position (model §13's teams), the first maximum of a uniform per valid action.
The data never enter the decision. SBL belief and estimate, depth-aware
band variances (the weights 1/s of the statistics only matter for the estimate).
"""

from __future__ import annotations

from nats_jax import sbl
from nats_jax.sensing import Sensor
from nats_jax.types import Params, Policy, Spec, View, policy


def make(spec: Spec, sensor: Sensor) -> Policy:
    model = sensor.model

    def decide(key, view: View, post, params: Params):
        valid = sensor.valid_actions(view.agent, view.pos, params)
        return sensor.uniform_action(key, valid)

    def estimate(post, params: Params):
        return sbl.support_estimate(model.mean(post))

    return policy(
        sensor.table, model.posterior, decide, estimate, sensor.belief_var, sensor=sensor,
        label="Rnd", color="tab:green", teams=True,
    )  # fmt: skip
