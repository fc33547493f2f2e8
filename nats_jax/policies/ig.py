"""IG: information-greedy over the field-of-view actions (model §5).

Score of action a: 0.5 log det(I + S_a^-1 X_a V X_a^T), which for one-hot rows and
the diagonal SBL posterior variance V (Gamma from EM on the agent's visible data) is
sum over valid slots q of 0.5 log(1 + V_{c_q} / s_q), s_q the belief's band variance.
The per-(cell, band) terms form an (M, B) table summed over each view by
`reward.make_view_sum`. Argmax over valid actions, ties to the lowest index (float
ties: views tied in exact arithmetic, e.g. unread cells in another slot order, can
differ in the last bit of their float32 sums, and then that bit decides; the sums run
in slot order, so that bit does not depend on the batch).
Deterministic: the key is unused, so agents with identical data choose identical
actions (the duplication the paper reports). Travel (alpha) is a NATS score term
and is ignored here. SBL belief and estimate. The information of every action is the
sensor's (`BeliefModel.information`; region sensing: 0.5 log(1 + x.V.x / sigma2) of
one dense row).
"""

from __future__ import annotations

import jax.numpy as jnp

from nats_jax import reward, sbl
from nats_jax.sensing import Sensor
from nats_jax.types import Params, Policy, Spec, View, policy


def gain_table(var, band_var):
    """(M, B) information of one reading of each cell in each band: 0.5 log(1 + V/s)."""
    return 0.5 * jnp.log1p(var[:, None] / band_var[None, :])


def make(spec: Spec, sensor: Sensor) -> Policy:
    model = sensor.model

    def decide(key, view: View, post, params: Params):
        ig = model.information(post, view.stats, sensor.belief_var(params))
        valid = sensor.valid_actions(view.agent, view.pos, params)
        return reward.argmax_first(jnp.where(valid, ig, -jnp.inf))

    def estimate(post, params: Params):
        return sbl.support_estimate(model.mean(post))

    return policy(
        sensor.table, model.posterior, decide, estimate, sensor.belief_var, sensor=sensor,
        label="IG", color="tab:orange",
    )  # fmt: skip
