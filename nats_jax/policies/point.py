"""Point: exhaustive point sensing in boustrophedon order (model §5).

Actions are the sensor's single-cell actions (`Sensor.point`): for the pyramid
`world.point_table`, action m stands on cell m and senses it alone, at band 0
(variance sigma2 * band_scale[0]); for region sensing the side-1 squares. The visit
order is boustrophedon: row h = 0 left to right (l ascending), row 1 right to left,
and so on. Agent j's n-th decision (View.agent = j, View.count = n decisions it made
before) senses order[(j + n * J) mod M], so agent j takes every J-th cell starting at j and wraps;
J is the number of agents taking part, min(Spec.J, Params.n_agents), so a program
whose agent axis is padded for a sweep over J keeps the stride of the real team.
Deterministic: key and data are unused. When all J agents make the same number of
decisions (sync mode, or async with jitter 0) the first M measurements sense every
cell exactly once; with async jitter an agent that runs ahead takes its next cell of
its own sub-sequence, so coverage within M is then only approximate.

Point sensing stands on the sensed cell, so a visibility matrix (occlusion) does not
restrict it and is ignored. SBL belief and estimate.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from nats_jax import sbl
from nats_jax.sensing import Sensor, SensorError
from nats_jax.types import Params, Policy, Spec, View, policy


def boustrophedon(n1: int, n2: int) -> np.ndarray:
    """int32 (M,): cell indices row by row, even rows l ascending, odd rows descending."""
    rows = np.arange(n1 * n2).reshape(n2, n1)
    rows[1::2] = rows[1::2, ::-1]
    return rows.reshape(-1).astype(np.int32)


def make(spec: Spec, sensor: Sensor) -> Policy:
    if sensor.point is None:
        raise SensorError(
            f"policy 'point' needs single-cell actions; sensor {sensor.name!r} has none"
        )
    sensor, of_cell = sensor.point()  # the sensor's single-cell actions, by cell
    grid, model = sensor.grid, sensor.model
    order = of_cell[jnp.asarray(boustrophedon(grid.n1, grid.n2))]
    M, J = grid.M, spec.J

    def decide(key, view: View, post, params: Params):
        # The stride is the number of agents taking part: J slots, of which only the
        # first n_agents are active when the agent axis is padded (Params.n_agents).
        n = jnp.minimum(J, params.n_agents)
        return order[(view.agent + view.count * n) % M].astype(jnp.int32)

    def estimate(post, params: Params):
        return sbl.support_estimate(model.mean(post))

    return policy(
        sensor.table, model.posterior, decide, estimate, sensor.belief_var, sensor=sensor,
        label="Point", color="tab:gray", teams=True,
    )  # fmt: skip
