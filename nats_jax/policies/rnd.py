"""Rnd: uniform over the valid field-of-view actions (DESIGN 5).

Each decision is the argmax of iid uniforms masked to the valid actions, which is an
exact uniform draw among them (ties have probability 0). The key is the only input
that matters; the data never enter the decision. SBL belief and estimate, depth-aware
band variances (the weights 1/s of the statistics only matter for the estimate).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nats_jax.policies.nats import sbl_estimate
from nats_jax.types import Params, Policy, Spec, View
from nats_jax.world import Grid, fov_table


def make(spec: Spec, grid: Grid, visibility=None) -> Policy:
    table = fov_table(grid, visibility)
    valid = jnp.asarray(table.any_valid)

    def belief_var(params: Params):
        return params.band_var

    def decide(key, view: View, params: Params):
        u = jax.random.uniform(key, valid.shape)
        return jnp.argmax(jnp.where(valid, u, -1.0)).astype(jnp.int32)

    return Policy(table=table, decide=decide, estimate=sbl_estimate(spec, belief_var),
                  belief_var=belief_var)
