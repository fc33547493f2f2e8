"""An external policy for nats_jax: optimistic (upper-confidence) search.

Not one of the built-ins, and not part of the package: put this folder on the path and
name the module,

    PYTHONPATH=examples nats-sim policy=ucb_search
    PYTHONPATH=examples nats-sim -m policy=nats,ucb_search k=1,5

Like every policy it is a module with `make(spec, grid, visibility=None) -> Policy`
(see `nats_jax.types.Policy` and the README's "Writing a policy").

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

from nats_jax import reward
from nats_jax.policies.nats import sbl_belief, sbl_estimate
from nats_jax.types import Params, Policy, Spec, View, policy
from nats_jax.world import N_BANDS, Grid, fov_table

KAPPA = 1.0  # weight of the uncertainty bonus


def make(spec: Spec, grid: Grid, visibility=None, kappa: float = KAPPA) -> Policy:
    table = fov_table(grid, visibility)  # the 4 M pyramid actions (occlusion applied)
    view_sum = reward.make_view_sum(table, grid, N_BANDS)  # (M, B) table -> (A,) sums
    valid = jnp.asarray(table.any_valid)

    def belief_var(params: Params):  # (B,) band variances the belief assumes
        return params.band_var

    def decide(key, view: View, post, params: Params):
        mu, var, _ = post  # SBL posterior (M,) each, of this agent's visible data
        gain = var[:, None] / (var[:, None] + belief_var(params)[None, :])  # (M, B)
        value = (mu + kappa * jnp.sqrt(var))[:, None] * gain
        return reward.argmax_first(jnp.where(valid, view_sum(value), -jnp.inf))

    return policy(table, sbl_belief(spec), decide, sbl_estimate, belief_var)
