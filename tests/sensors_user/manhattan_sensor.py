"""A user's sensor whose travel is not straight-line: the pyramid's views (model §2),
agents moving along the grid's rows and columns, so the metres from cell p to an
action's cell are |dx| + |dy| (`Sensor.distances`: the one source of every metre, the
loop's task durations, NATS's travel term and CAST's imagined steps)."""

from __future__ import annotations

import jax.numpy as jnp

from nats_jax.sensing import Sensor, pyramid
from nats_jax.world import Grid


def make(spec, grid: Grid, visibility=None) -> Sensor:
    base = pyramid.make(spec, grid, visibility)
    x, y = (jnp.asarray(grid.xy[:, i]) for i in (0, 1))
    at = jnp.asarray(base.table.pos)

    def distances(pos):
        return jnp.abs(x[at] - x[pos]) + jnp.abs(y[at] - y[pos])

    return base._replace(name="manhattan_sensor", distances=distances)
