"""A user's sensor for nats_jax: a disc-shaped field of view around the agent.

Not one of the built-ins, and not part of the package: put this folder on the path and
name the module,

    PYTHONPATH=examples nats-sim sensing=disc_sensor policy=nats
    PYTHONPATH=examples nats-sim sensing=disc_sensor +sensing.radius=3 policy=rnd

Like every sensor it is a module with `make(spec, grid, visibility=None) -> Sensor`
(see `nats_jax.sensing` and the README's "Writing a sensor"), here with an optional
`validate(spec, params, options)` for its own key.

The model. An action stands on a cell p (A = M actions; the agent stands on p). It
reads, once each, every cell c of the grid within Euclidean distance `radius` cells of
p (`sensing.radius`, default 2; an integer in [1, 8]) that p can see (occlusion,
`visibility`). The reading of a cell at distance d has noise variance

    sigma2 * (1 + b^2),   b = round(d), the slot's ring (band) 0 .. radius,

so the agent's own cell reads at sigma2 and the rim at sigma2 (1 + radius^2). The world
draws readings with the configured noise model (`noise.model`: one-sided clipped or
gaussian, `nats_jax.world.observe`) and the belief assumes these variances. Readings are
one-hot, so the belief keeps per-cell sums (`CellStats`) and every built-in policy
runs with it, NATS's expected error and IG summed over each disc by a gather
(`nats_jax.sensing.pyramid.one_hot` does all of that from the action table).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from nats_jax.sensing import Sensor, pyramid
from nats_jax.world import ActionTable, Grid

RADIUS = 2  # default sensing.radius, in cells
MAX_RADIUS = 8


def offsets(radius: int):
    """(dl, dh, ring) of the disc's cells relative to the agent, ring = round(distance)."""
    r = int(radius)
    dh, dl = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    dl, dh = dl.ravel(), dh.ravel()
    keep = dl * dl + dh * dh <= r * r
    dl, dh = dl[keep], dh[keep]
    return dl, dh, np.rint(np.sqrt(dl * dl + dh * dh)).astype(np.int32)


def disc_table(grid: Grid, radius: int, visibility=None) -> ActionTable:
    """Action p: the disc around cell p, slots outside the grid (or hidden) invalid."""
    dl, dh, ring = offsets(radius)
    M = grid.M
    p = np.arange(M)
    h, l = np.divmod(p, grid.n1)
    hh, ll = h[:, None] + dh[None, :], l[:, None] + dl[None, :]
    ok = (hh >= 0) & (hh < grid.n2) & (ll >= 0) & (ll < grid.n1)
    cells = np.where(ok, hh * grid.n1 + ll, M)
    if visibility is not None:
        ok &= np.asarray(visibility, bool)[p[:, None], np.minimum(cells, M - 1)]
        cells = np.where(ok, cells, M)
    band = np.broadcast_to(ring, cells.shape).astype(np.int32)
    return ActionTable(cells.astype(np.int32), band, ok, ok.any(axis=1), p.astype(np.int32))


def validate(spec, params, options: dict):
    """This sensor's keys: `radius`, an integer in [1, MAX_RADIUS]."""
    for key in options:
        if key != "radius":
            return f"sensing.{key}", options[key], "no such key (sensing=disc_sensor has: radius)"
    r = options.get("radius", RADIUS)
    if isinstance(r, bool) or not isinstance(r, int) or not 1 <= r <= MAX_RADIUS:
        return "sensing.radius", r, f"an integer in [1, {MAX_RADIUS}]"
    return None


def make(spec, grid: Grid, visibility=None) -> Sensor:
    radius = int(dict(spec.sensor_options).get("radius", RADIUS))
    scale = 1.0 + np.arange(radius + 1, dtype=float) ** 2  # (B,) by ring

    def variances(params):  # (B,) noise variance of each ring
        return params.sigma2 * jnp.asarray(scale, params.sigma2.dtype)

    return pyramid.one_hot(
        "disc_sensor",
        grid,
        disc_table(grid, radius, visibility),
        world_var=variances,
        belief_var=variances,
        em_iters=spec.em_iters,
        one_sided=spec.one_sided,
        n_bands=radius + 1,
    )
