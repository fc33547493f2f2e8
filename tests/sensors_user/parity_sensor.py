"""A user's sensor whose agents differ: single-cell actions (A = M, action a reads cell
a at sigma2), agent j may take only the actions of its parity, a % 2 == j % 2
(`Sensor.agent_candidates`); readings and travel are the table's defaults."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from nats_jax.sensing import Sensor, pyramid
from nats_jax.world import Grid, point_table


def make(spec, grid: Grid, visibility=None) -> Sensor:
    table = point_table(grid)
    base = pyramid.one_hot(
        "parity_sensor", grid, table,
        world_var=lambda params: params.sigma2[None],
        belief_var=lambda params: params.sigma2[None],
        em_iters=spec.em_iters, one_sided=spec.one_sided, n_bands=1,
    )  # fmt: skip
    cells, valid = jnp.asarray(table.cells), jnp.asarray(table.valid)
    parity = jnp.asarray(np.arange(cells.shape[0]) % 2)

    def agent_candidates(agent, pos, params):
        ok = valid & (parity == agent % 2)[:, None]
        return cells, jnp.broadcast_to(params.sigma2, cells.shape), ok

    return base._replace(agent_candidates=agent_candidates)
