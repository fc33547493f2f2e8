"""Rnd: uniform over the valid field-of-view actions (DESIGN 5).

Validity is static, so the valid action indices are listed once and each decision
draws one uniform integer index into that list (`jax.random.randint`, whose modulo
bias is negligible): uniform over the valid actions at the cost of one random draw
per decision. (A masked argmax of A = 4M uniforms is equally uniform but drawing
them dominated the step: about 3x slower on the default cell on CPU.)
The data never enter the decision. SBL belief and estimate, depth-aware
band variances (the weights 1/s of the statistics only matter for the estimate).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax.policies.nats import sbl_belief, sbl_estimate
from nats_jax.types import Params, Policy, Spec, View, policy
from nats_jax.world import Grid, fov_table


def make(spec: Spec, grid: Grid, visibility=None) -> Policy:
    if spec.sensing == "region":
        from nats_jax import region

        return region.make_policy(spec, grid, "rnd")
    table = fov_table(grid, visibility)
    valid = np.flatnonzero(table.any_valid)
    # A table without valid actions is rejected at config validation; keep shapes legal.
    choices = jnp.asarray((valid if valid.size else np.zeros(1)).astype(np.int32))

    def belief_var(params: Params):
        return params.band_var

    def decide(key, view: View, post, params: Params):
        return choices[jax.random.randint(key, (), 0, choices.shape[0])]

    return policy(table, sbl_belief(spec), decide, sbl_estimate, belief_var)
