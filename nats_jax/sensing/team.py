"""Teams of sensors over one world (model §13): GUTS's ground and aerial robots.

A team gives every agent slot j a sensor kind (`ground` | `aerial`), a noise scale c_j
(its readings' variances are c_j times the sensor's) and a speed v_j (a multiple of
`sim.speed`). Both kinds act on the same action space, the cell to go to (A = M,
action m = cell m), so one belief and one choice serve the whole team; what differs is
what an agent reads on arriving (`Team.read`, by kind and position):

- `ground`: standing at cell p it reads every cell c within Chebyshev distance
  d <= R (R = 3) with variance sigma2 * [1/5, 1, 4, 9][d] / v(p, c)^2, v the terrain's
  visibility fraction of c from p (1 on open ground); cells with v below
  `terrain.visible_fraction` are not read. Slots: the (2R + 1)^2 offsets, row by row.
- `aerial`: flying from cell p to cell a it reads every cell of the Bresenham line from
  p to a (both ends, no occlusion) with variance 8 sigma2; actions farther than
  `team.aerial_range` cells (Chebyshev) are invalid. The lines are a static table
  over the relative offsets, so a reading is a gather.

A team is an ordinary sensor with its own per-agent hooks (`nats_jax.sensing.Sensor`):
`agent_read`, agent j's reading by its kind and position, each slot with its variance
times c_j, so the loop weighs it by 1 / (c_j * variance) (`Sensor.reading`) and the
statistics stay per-cell sums of 1/s and y/s, the belief the SBL of model §3
(`pyramid.cells_model`'s posterior and draw); `agent_candidates`, its (A, Q) reads of
every action, on which NATS's expected error is model §4's per-cell sum over the slots
with their own variances (`sensing.candidate_error`) and the valid actions those with
a valid slot; `agent_pace`, inv_speed / v_j. A team's history rows hold cells that
depend on the position (aerial lines), so the history-read belief (latency > 0) is
refused by `validate`; communication off is p_drop = 1 ("received" sums).

Built when `spec.team` is set (`sensing.load`): `make(spec, grid, visibility)`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax.sensing import Sensor, pyramid, table_distances
from nats_jax.world import ActionTable, Grid, noise_one_sided, observe

KINDS = ("ground", "aerial")
GROUND_SCALE = (0.2, 1.0, 4.0, 9.0)  # variance / sigma2 at Chebyshev distance d = 0..3
AERIAL_SCALE = 8.0  # aerial readings: variance 8 sigma2


def ground_slots(grid: Grid, fraction=None, visible_fraction: float = 0.5, R: int = 3):
    """Static (cells int32 (M, Q), mult (M, Q), valid bool (M, Q)) of the ground sensor:
    standing at cell p, slot q reads offset (dl, dh) (row by row over [-R, R]^2) with
    variance sigma2 * mult, mult = GROUND_SCALE[d] / v^2, d = max(|dl|, |dh|), v =
    fraction[p, c] (1 without one); invalid (off the grid, or v < visible_fraction):
    cell M, mult 1."""
    n1, n2, M = grid.n1, grid.n2, grid.M
    h, l = np.divmod(np.arange(M), n1)
    dh, dl = (x.reshape(-1) for x in np.mgrid[-R : R + 1, -R : R + 1])
    d = np.maximum(np.abs(dl), np.abs(dh))
    hh, ll = h[:, None] + dh[None, :], l[:, None] + dl[None, :]
    inside = (hh >= 0) & (hh < n2) & (ll >= 0) & (ll < n1)
    c = np.where(inside, hh * n1 + ll, M)
    if fraction is None:
        v = np.ones(c.shape)
    else:
        fr = np.asarray(fraction, np.float64)
        v = np.where(inside, fr[np.arange(M)[:, None], np.minimum(c, M - 1)], 0.0)
    valid = inside & (v >= visible_fraction) & (v > 0)
    scale = np.asarray(GROUND_SCALE + (GROUND_SCALE[-1],) * max(0, R - 3))[d]
    mult = np.where(valid, scale[None, :] / np.where(valid, v, 1.0) ** 2, 1.0)
    return np.where(valid, c, M).astype(np.int32), mult, valid


def bresenham(dl: int, dh: int) -> list[tuple[int, int]]:
    """The cells (l, h) of the Bresenham line from (0, 0) to (dl, dh), both ends, in
    order (max(|dl|, |dh|) + 1 cells)."""
    x, y, out = 0, 0, []
    ax, ay = abs(dl), abs(dh)
    sx, sy = (1 if dl > 0 else -1), (1 if dh > 0 else -1)
    err = ax - ay
    while True:
        out.append((x, y))
        if (x, y) == (dl, dh):
            return out
        e2 = 2 * err
        if e2 > -ay:
            err -= ay
            x += sx
        if e2 < ax:
            err += ax
            y += sy


def aerial_lines(grid: Grid, R: int | None = None):
    """Static line tables over relative offsets (dl, dh), |dl| < n1, |dh| < n2:
    (dl_q, dh_q int32 (2 n2 - 1, 2 n1 - 1, L), valid bool (same)), indexed by
    [dh + n2 - 1, dl + n1 - 1]; L = min(R, max(n1, n2) - 1) + 1 slots; offsets farther
    than R (Chebyshev) have no valid slot."""
    n1, n2 = grid.n1, grid.n2
    far = max(n1, n2) - 1
    L = min(far if R is None else R, far) + 1
    DL = np.zeros((2 * n2 - 1, 2 * n1 - 1, L), np.int32)
    DH, V = np.zeros_like(DL), np.zeros(DL.shape, bool)
    for i, dh in enumerate(range(-(n2 - 1), n2)):
        for j, dl in enumerate(range(-(n1 - 1), n1)):
            if R is not None and max(abs(dl), abs(dh)) > R:
                continue
            line = bresenham(dl, dh)
            for q, (x, y) in enumerate(line):
                DL[i, j, q], DH[i, j, q], V[i, j, q] = x, y, True
    return DL, DH, V


def make(spec, grid: Grid, visibility=None) -> Sensor:
    """The team sensor of `spec.team` on `grid` (terrain: `spec.terrain`'s visibility
    fraction, model §13's v; `visibility`, the thresholded matrix, is not needed)."""
    ts = spec.team
    frac, vf = None, 0.5
    if spec.terrain is not None:
        from nats_jax.terrain import fraction_for_spec

        frac, vf = fraction_for_spec(spec.terrain), spec.terrain.visible_fraction
    M, n1, n2 = grid.M, grid.n1, grid.n2
    kinds = tuple(k for k in KINDS if k in ts.kinds)
    gc, gm, gv = ground_slots(grid, frac, vf, ts.ground_radius)
    DL, DH, AV = aerial_lines(grid, ts.aerial_range)
    Q = max(gc.shape[1], DL.shape[2])  # slots of a reading, either kind

    def padq(x, v):
        return np.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, Q - x.shape[-1])], constant_values=v)

    gc, gm, gv = jnp.asarray(padq(gc, M)), jnp.asarray(padq(gm, 1.0)), jnp.asarray(padq(gv, False))
    DL, DH, AV = (jnp.asarray(padq(x, v)) for x, v in ((DL, 0), (DH, 0), (AV, False)))
    hh, ll = (jnp.asarray(x, jnp.int32) for x in np.divmod(np.arange(M), n1))

    def read_ground(pos, a, params):
        return gc[a], params.sigma2 * gm[a].astype(params.sigma2.dtype), gv[a]

    def read_aerial(pos, a, params):
        i, j = hh[a] - hh[pos] + n2 - 1, ll[a] - ll[pos] + n1 - 1
        ok = AV[i, j]
        c = jnp.where(ok, (hh[pos] + DH[i, j]) * n1 + ll[pos] + DL[i, j], M)
        return c, jnp.full(Q, AERIAL_SCALE, params.sigma2.dtype) * params.sigma2, ok

    branches = [{"ground": read_ground, "aerial": read_aerial}[k] for k in kinds]

    def read(kind, pos, a, params):
        if len(branches) == 1:
            return branches[0](pos, a, params)
        return jax.lax.switch(
            kind, [lambda p, x, q, f=f: f(p, x, q) for f in branches], pos, a, params
        )

    def reads(kind, pos, params):
        return jax.vmap(lambda a: read(kind, pos, a, params))(jnp.arange(M))

    kind = jnp.asarray([kinds.index(k) for k in ts.kinds], jnp.int32)
    scale, speed = jnp.asarray(ts.scales), jnp.asarray(ts.speeds)

    def agent_read(key, beta, a, params, agent, pos):
        """Agent `agent`'s reading (its kind, at cell pos, its noise scale c_j)."""
        c, var, ok = read(kind[agent], pos, a, params)
        var = var * scale[agent].astype(var.dtype)
        one_sided = noise_one_sided(spec.one_sided, params)
        return c, var, ok, observe(key, beta, c, ok, var, params.mu_s, one_sided)

    def agent_candidates(agent, pos, params):
        """(cells, var, valid) (A, Q) of every action of `agent` (its kind, at cell pos,
        its noise scale)."""
        c, var, ok = reads(kind[agent], pos, params)
        return c, var * scale[agent].astype(var.dtype), ok

    def agent_pace(agent, params):
        return params.inv_speed / speed[agent]

    # The static table: actions are cells (pos = a); its slots are the ground view
    # (what `render` and the checks read; every cell can be stood on or flown to).
    cells0 = np.asarray(gc)
    table = ActionTable(
        cells=cells0,
        band=np.zeros(cells0.shape, np.int32),
        valid=np.asarray(gv),
        any_valid=np.ones(M, bool),
        pos=np.arange(M, dtype=np.int32),
    )
    base = pyramid.cells_model(grid, table, 1, spec.em_iters)

    def no_history(*_):
        raise NotImplementedError("a team's readings are not rebuilt from the history")

    model = base._replace(gather=no_history, expected_error=no_history, information=no_history)

    def measure(key, beta, a, params):  # agent 0's kind standing at a (no position)
        c, var, ok = read(kind[0], a, a, params)
        return (
            c,
            jnp.zeros(Q, jnp.int32),
            ok,
            observe(key, beta, c, ok, var, params.mu_s, noise_one_sided(spec.one_sided, params)),
        )

    def render(a):
        return jnp.zeros(M + 1, bool).at[gc[a]].set(gv[a])[:M]

    def point():
        return sensor, jnp.arange(M, dtype=jnp.int32)

    sensor = Sensor(
        name="team",
        grid=grid,
        table=table,
        slots=Q,
        measure=measure,
        belief_var=lambda params: params.sigma2[None],
        distances=table_distances(grid, table),
        model=model,
        point=point,
        render=render,
        agent_read=agent_read,
        agent_candidates=agent_candidates,
        agent_pace=agent_pace,
    )
    return sensor
