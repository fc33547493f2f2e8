"""Moving targets (model §16): the world's walk and the one-step kernel beliefs predict with.

The world. Between two events at t0 < t1 every target draws n ~ Poisson(rate (t1 - t0))
steps, capped at `max_steps` (the draw is min(Poisson, cap): the mass above the cap
sits on the cap). Each step goes to a uniformly chosen 4-neighbour inside the grid (a
corner cell has 2, an edge cell 3, an interior cell 4); a step onto a cell that holds
a target is not taken (the target stays, the step is spent). The steps are taken in
sub-steps r = 0 .. cap - 1, all targets with n > r together: a target whose chosen
cell was empty before the sub-step moves unless a target on a lower-index cell chose
the same cell (that one moves); so no two targets ever share a cell, and a lone
target's walk is exactly the kernel below. The targets are the cells of the signal
beta that hold mu_s; they keep that value.

The kernel. W is the one-step kernel of a lone target: from cell c to each in-grid
4-neighbour with probability 1 / deg(c). The capped step count gives
    P_dt = sum_{n < cap} Pois(n; rate dt) W^n + P(N >= cap) W^cap,
and `predict` pushes per-cell probabilities through it, p <- P_dt^T p. With k targets
and the no-collision rule the exact motion of the joint state is not a product of
these (a blocked step stays); the beliefs of model §16 treat the cells' marginals as
if each target walked alone (exact for k = 1).

Grid layout: cell m = h n1 + l (`world.make_grid`): l the column, h the row.
Neighbour order (the direction index): -n1 (h - 1), -1 (l - 1), +1 (l + 1), +n1 (h + 1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

MOTIONS = ("static", "walk")


def neighbours(n1: int, n2: int) -> tuple[np.ndarray, np.ndarray]:
    """(nbr (M, 4) int32, ok (M, 4) bool): each cell's 4-neighbours in direction order
    (module docstring) and which lie inside the grid (nbr is the cell itself where not)."""
    m = np.arange(n1 * n2)
    h, l = np.divmod(m, n1)
    off = np.array([-n1, -1, 1, n1])
    ok = np.stack([h > 0, l > 0, l < n1 - 1, h < n2 - 1], axis=-1)
    nbr = np.where(ok, m[:, None] + off[None, :], m[:, None])
    return nbr.astype(np.int32), ok


def step_law(mean, cap: int):
    """(cap + 1,) probabilities of the capped step count min(Poisson(mean), cap)."""
    mean = jnp.asarray(mean)
    n = jnp.arange(cap, dtype=mean.dtype)
    logf = jax.scipy.special.gammaln(n + 1.0)
    safe = jnp.where(mean > 0, mean, 1.0)
    pmf = jnp.where(mean > 0, jnp.exp(n * jnp.log(safe) - safe - logf), (n == 0).astype(mean.dtype))
    return jnp.concatenate([pmf, jnp.maximum(1.0 - jnp.sum(pmf), 0.0)[None]])


def step_counts(key, n_cells: int, mean, cap: int):
    """int32 (n_cells,) iid min(Poisson(mean), cap) by inverting the CDF of `step_law`
    (mean 0: all 0): the number of CDF values <= u, found by bisection (the CDF is a
    cumulative sum of probabilities >= 0, so it never decreases), not by an
    (n_cells, cap) comparison."""
    cdf = jnp.cumsum(step_law(mean, cap)[:cap])
    u = jax.random.uniform(key, (n_cells,), dtype=jnp.asarray(mean).dtype)
    return jnp.searchsorted(cdf, u, side="right").astype(jnp.int32)


def walk(key, occ, n1: int, n2: int, mean, cap: int):
    """bool (M,): the occupied cells after one interval's walk of every target in `occ`
    (module docstring), mean = rate dt steps per target."""
    M = n1 * n2
    nbr_np, ok_np = neighbours(n1, n2)
    nbr, ok = jnp.asarray(nbr_np), jnp.asarray(ok_np)
    deg = jnp.sum(ok, axis=-1)
    cum = jnp.cumsum(ok, axis=-1)  # the j-th in-grid neighbour is the first with cum > j
    kc, kd = jax.random.split(key)
    cells = jnp.arange(M, dtype=jnp.int32)

    def sub_step(carry):  # sub-step r: every target with n > r steps
        r, occ, n = carry
        u = jax.random.uniform(jax.random.fold_in(kd, r), (M,))
        j = jnp.minimum((u * deg).astype(jnp.int32), deg - 1)
        d = jnp.argmax(cum > j[:, None], axis=-1)
        dest = jnp.take_along_axis(nbr, d[:, None], axis=-1)[:, 0]
        mover = occ & (n > r)
        first = jnp.full(M, M, jnp.int32).at[jnp.where(mover, dest, M)].min(cells, mode="drop")
        go = mover & ~occ[dest] & (first[dest] == cells)
        to = jnp.where(go, dest, M)
        occ = (occ & ~go).at[to].set(True, mode="drop")
        n = jnp.where(go, 0, n).at[to].set(n, mode="drop")  # the counts go with the target
        return r + 1, occ, n

    def more(carry):  # a sub-step moves nothing once no target has n > r: stop there
        r, occ, n = carry
        return (r < cap) & jnp.any(occ & (n > r))

    # A loop, not `cap` copies of the sub-step in the program (world.max_steps=50 took
    # 43 s to compile unrolled); the sub-steps it skips would change nothing.
    n = step_counts(kc, M, mean, cap)
    return jax.lax.while_loop(more, sub_step, (jnp.int32(0), occ, n))[1]


def push(p, n1: int, n2: int):
    """W^T p (M,): one step of every cell's mass to its in-grid 4-neighbours, 1 / deg each."""
    nbr_np, ok_np = neighbours(n1, n2)
    deg = jnp.asarray(ok_np.sum(axis=-1), p.dtype)
    q = (p / deg).reshape(n2, n1)
    z = jnp.zeros_like(q)
    out = (
        z.at[:-1, :]
        .add(q[1:, :])  # from h + 1 to h
        .at[1:, :]
        .add(q[:-1, :])  # from h - 1 to h
        .at[:, :-1]
        .add(q[:, 1:])
        .at[:, 1:]
        .add(q[:, :-1])
    )
    return out.reshape(-1)


def predict(p, n1: int, n2: int, mean, cap: int):
    """P_dt^T p (module docstring) of per-cell probabilities p (M,), mean = rate dt."""
    law = step_law(mean, cap).astype(p.dtype)
    out, q = law[0] * p, p
    # Unrolled, not a loop as in `walk`: XLA fuses the unrolled sum with other roundings
    # (a last-bit difference from a loop), and the reference results are this one's.
    for n in range(1, cap + 1):
        q = push(q, n1, n2)
        out = out + law[n] * q
    return out
