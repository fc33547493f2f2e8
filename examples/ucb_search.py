"""An external policy for nats_jax: optimistic (upper-confidence) search.

Not one of the built-ins, and not part of the package: put this folder on the path and
name the module,

    PYTHONPATH=examples nats-sim policy=ucb_search
    PYTHONPATH=examples nats-sim -m policy=nats,ucb_search k=1,5

Like every policy it is a module with `make(spec, sensor) -> Policy` (see
`nats_jax.types.Policy` and the README's "Writing a policy"), built on the sensor it
acts with: its actions, its belief model and its band variances. It reads per-cell
sums (`needs="cells"`: one-hot sensors, the pyramid or examples/disc_sensor.py) and
declares how its lines show in figures (`label`, `color`).

The rule: the value of a reading of cell c at band variance s is the optimistic signal
`mu_c + KAPPA * sqrt(V_c)` weighted by the Kalman gain `V_c / (V_c + s)`, the share of
the cell's uncertainty the reading would remove; an action scores the sum over the
valid slots of its view, and the agent takes the best valid action (ties: the lowest
index). `mu`, `V` are the SBL posterior of the agent's visible data. Cells that look
like targets and cells not yet seen both attract; a cell seen often at low noise does
not. Deterministic given the data (the key is unused). Estimate: the SBL support.
"""

from __future__ import annotations

import jax.numpy as jnp

from nats_jax import reward, sbl
from nats_jax.sensing import Sensor, pyramid
from nats_jax.types import Params, Policy, Spec, View, policy
from nats_jax.world import N_BANDS

KAPPA = 1.0  # weight of the uncertainty bonus


def make(spec: Spec, sensor: Sensor, kappa: float = KAPPA) -> Policy:
    table, model = sensor.table, sensor.model  # the pyramid: 4 M views, occlusion applied
    view_sum = pyramid.view_sum(sensor.grid, table, N_BANDS)  # (M, B) table -> (A,) sums

    def decide(key, view: View, post, params: Params):
        mu, var, _ = post  # SBL posterior (M,) each, of this agent's visible data
        s = sensor.belief_var(params)  # (B,) band variances the belief assumes
        gain = var[:, None] / (var[:, None] + s[None, :])  # (M, B)
        value = (mu + kappa * jnp.sqrt(var))[:, None] * gain
        valid = sensor.valid_actions(view.agent, view.pos, params)  # the agent's mask (A,)
        return reward.argmax_first(jnp.where(valid, view_sum(value), -jnp.inf))

    def estimate(post, params: Params):
        return sbl.support_estimate(model.mean(post))

    return policy(
        table, model.posterior, decide, estimate, sensor.belief_var, sensor=sensor,
        needs="cells",  # the posterior is (mu, V, gamma) of per-cell sums
        label="UCB", color="tab:pink",
    )  # fmt: skip
