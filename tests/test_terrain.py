"""Tests for nats_jax/terrain.py: height maps, line-of-sight visibility, cache (model §2)."""

from __future__ import annotations

import os
import sys

import jax
import numpy as np
import pytest

from nats_jax import terrain as T
from nats_jax import world

CELL, FINE = 20.0, 5.0  # factor 4 on the small test grids


def _flat(n1, n2, factor=4, z=0.0):
    return np.full((n2 * factor, n1 * factor), z)


def _cell(n1, h, l):
    return h * n1 + l


def _perm(n1, n2, fn):
    """Cell permutation P[m] of a grid symmetry (h, l) -> fn(h, l)."""
    h, l = np.divmod(np.arange(n1 * n2), n1)
    h2, l2 = fn(h, l)
    return h2 * n1 + l2


def _reference_fraction(ter, observer_height, S, N, target_height=0.0, tol=1e-3):
    """Independent float64 NumPy implementation of the documented definition."""
    h = ter.heights
    H, W = h.shape
    cs, fs = ter.cell_size, ter.fine_size

    def ground(x, y):
        u = np.clip((x + cs / 2) / fs - 0.5, 0, W - 1)  # fine column coordinate
        v = np.clip((y + cs / 2) / fs - 0.5, 0, H - 1)
        j0 = np.minimum(np.floor(u).astype(int), max(W - 2, 0))
        i0 = np.minimum(np.floor(v).astype(int), max(H - 2, 0))
        j1, i1 = np.minimum(j0 + 1, W - 1), np.minimum(i0 + 1, H - 1)
        a, b = u - j0, v - i0
        return (1 - b) * ((1 - a) * h[i0, j0] + a * h[i0, j1]) + b * (
            (1 - a) * h[i1, j0] + a * h[i1, j1]
        )

    xy = ter.grid.xy
    off = ((np.arange(S) + 0.5) / S - 0.5) * cs
    oy, ox = np.meshgrid(off, off, indexing="ij")
    t = np.arange(1, N + 1) / (N + 1)
    M = ter.M
    frac = np.zeros((M, M))
    for p in range(M):
        ex, ey = xy[p]
        ez = ground(ex, ey) + observer_height
        for c in range(M):
            tx, ty = (xy[c, 0] + ox).ravel(), (xy[c, 1] + oy).ravel()
            tz = ground(tx, ty) + target_height
            d = np.hypot(tx - ex, ty - ey)[:, None]
            x = ex + t * (tx - ex)[:, None]
            y = ey + t * (ty - ey)[:, None]
            z = ez + t * (tz - ez)[:, None]
            interior = (t * d >= fs) & (d - t * d >= fs)
            blocked = interior & (z < ground(x, y) - tol)
            frac[p, c] = (~blocked.any(axis=1)).mean()
    np.fill_diagonal(frac, 1.0)
    return frac


# ---------------------------------------------------------------- height maps


def test_generate_exact_relief_deterministic_and_seed_dependent():
    a = T.generate_height_map(7, (48, 64))
    assert a.shape == (48, 64) and a.dtype == np.float64
    assert a.min() == 0.0 and a.max() - a.min() == 21.0  # exact, no tolerance
    np.testing.assert_array_equal(a, T.generate_height_map(7, (48, 64)))
    b = T.generate_height_map(8, (48, 64))
    assert np.abs(a - b).mean() > 1.0  # metres: different seeds, different terrain
    c = T.generate_height_map(7, (30, 50), relief_m=3.5, beta=1.5)
    assert c.max() - c.min() == 3.5
    k = jax.random.key(1)
    np.testing.assert_array_equal(
        T.generate_height_map(k, (20, 20)), T.generate_height_map(k, (20, 20))
    )
    assert np.ptp(T.generate_height_map(k, (20, 20))) == 21.0
    np.testing.assert_array_equal(T.generate_height_map(0, (8, 8), relief_m=0.0), 0.0)


def test_generate_beta_controls_roughness():
    """Larger beta = steeper spectrum = smoother map (mean pixel-to-pixel step, same relief)."""
    rough = [
        np.abs(np.diff(T.generate_height_map(0, (64, 64), beta=b), axis=1)).mean()
        for b in (1.2, 2.0, 2.8)
    ]
    assert rough[0] > 1.5 * rough[1] and rough[1] > 1.5 * rough[2]


def test_load_npy_round_trip_and_errors(tmp_path, monkeypatch):
    h = T.generate_height_map(0, (12, 9)).astype(np.float32)
    np.save(tmp_path / "h.npy", h)
    got = T.load_height_map(tmp_path / "h.npy")
    assert got.dtype == np.float64 and got.shape == (12, 9)
    np.testing.assert_array_equal(got, h.astype(np.float64))
    np.save(tmp_path / "i.npy", np.arange(6, dtype=np.int16).reshape(2, 3))
    np.testing.assert_array_equal(
        T.load_height_map(str(tmp_path / "i.npy")), np.arange(6.0).reshape(2, 3)
    )

    np.save(tmp_path / "3d.npy", np.zeros((2, 3, 4)))
    with pytest.raises(ValueError, match="2-D"):
        T.load_height_map(tmp_path / "3d.npy")
    bad = np.zeros((4, 4))
    bad[1, 2] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    with pytest.raises(ValueError, match="non-finite"):
        T.load_height_map(tmp_path / "nan.npy")
    bad[1, 2] = np.inf
    np.save(tmp_path / "inf.npy", bad)
    with pytest.raises(ValueError, match="non-finite"):
        T.load_height_map(tmp_path / "inf.npy")
    (tmp_path / "h.csv").write_text("1,2\n3,4\n")
    with pytest.raises(ValueError, match="extension"):
        T.load_height_map(tmp_path / "h.csv")
    monkeypatch.setitem(sys.modules, "rasterio", None)  # as if rasterio were not installed
    with pytest.raises(ImportError, match=r"nats_jax\[geotiff\]"):
        T.load_height_map(tmp_path / "dem.tif")


def test_make_terrain_sizes_and_errors():
    ter = T.make_terrain(np.zeros((5 * 4, 7 * 4)), CELL, FINE)
    assert (ter.n1, ter.n2, ter.factor, ter.M) == (7, 5, 4, 35)
    assert (ter.grid.n1, ter.grid.n2, ter.grid.cell_size) == (7, 5, CELL)
    np.testing.assert_array_equal(ter.grid.xy, world.make_grid(7, 5, CELL).xy)
    with pytest.raises(ValueError, match="integer"):
        T.make_terrain(np.zeros((20, 28)), 20.0, 3.0)
    with pytest.raises(ValueError, match="multiple"):
        T.make_terrain(np.zeros((21, 28)), CELL, FINE)
    cropped = T.make_terrain(np.zeros((23, 30)), CELL, FINE, crop=True)
    assert cropped.heights.shape == (20, 28) and (cropped.n1, cropped.n2) == (7, 5)
    with pytest.raises(ValueError, match="2-D"):
        T.make_terrain(np.zeros(16), CELL, FINE)


# ---------------------------------------------------------------- visibility


@pytest.mark.parametrize("tilt", [(0.0, 0.0), (0.08, -0.05)])
def test_flat_and_planar_ground_all_visible(tilt):
    n1, n2 = 6, 5
    H, W = n2 * 4, n1 * 4
    i, j = np.mgrid[0:H, 0:W]
    h = 3.0 + tilt[0] * j * FINE + tilt[1] * i * FINE  # a plane: bilinear is exact
    frac = T.visibility_fraction(T.make_terrain(h, CELL, FINE))
    assert frac.shape == (30, 30) and frac.dtype == np.float32
    np.testing.assert_array_equal(frac, 1.0)


def test_wall_blocks_cells_behind_it():
    """A 50 m wall along the middle of cell column l = 3 (all rows) splits the field."""
    n1, n2 = 7, 5
    h = _flat(n1, n2)
    h[:, 3 * 4 + 1 : 3 * 4 + 3] = 50.0  # fine columns 13, 14 (inside cell column 3)
    ter = T.make_terrain(h, CELL, FINE)
    frac = T.visibility_fraction(ter, observer_height=2.0)
    _, l = np.divmod(np.arange(ter.M), n1)
    west, east = l <= 2, l >= 4
    np.testing.assert_array_equal(frac[np.ix_(west, east)], 0.0)  # behind the wall: hidden
    np.testing.assert_array_equal(frac[np.ix_(east, west)], 0.0)
    np.testing.assert_array_equal(frac[np.ix_(west, west)], 1.0)  # own side: seen
    np.testing.assert_array_equal(frac[np.ix_(east, east)], 1.0)
    vis = frac >= 0.5
    # The wall also removes the slots behind it from the field-of-view actions.
    table = world.fov_table(ter.grid, vis)
    a = _cell(n1, 2, 2) * 4 + 1  # standing at (h=2, l=2), looking east
    seen = set(table.cells[a][table.valid[a]].tolist())
    assert seen and all(c % n1 <= 3 for c in seen)  # nothing east of the wall's column
    assert world.fov_table(ter.grid).valid[a].sum() > table.valid[a].sum()


def test_low_wall_does_not_block_tall_observer():
    """The same wall seen by an observer whose eye clears it: everything visible."""
    n1, n2 = 7, 5
    h = _flat(n1, n2)
    h[:, 13:15] = 1.0
    frac = T.visibility_fraction(
        T.make_terrain(h, CELL, FINE), observer_height=30.0, target_height=30.0
    )
    np.testing.assert_array_equal(frac, 1.0)


def test_symmetric_in_p_c_for_equal_heights():
    """Flat ground with a wall symmetric about the field centre, eye and target both 2 m up,
    one sample at the cell centre: the segment p->c is c->p reversed, so frac = frac.T."""
    n1, n2 = 7, 7
    h = _flat(n1, n2)
    h[10:18, 13:15] = 40.0  # a short wall, mirror-symmetric in both axes of the field
    frac = T.visibility_fraction(
        T.make_terrain(h, CELL, FINE), observer_height=2.0, samples_per_cell=1, target_height=2.0
    )
    assert 0.1 < (frac == 0).mean() and (frac == 1).mean() > 0.5  # non-trivial geometry
    assert set(np.unique(frac)) <= {0.0, 1.0}
    np.testing.assert_array_equal(frac, frac.T)


def test_grid_mirrors_permute_the_fraction():
    """A generic terrain mirrored left-right, up-down, or turned by a half: the fraction
    matrix is the original one with rows and columns permuted by the grid symmetry.
    Tolerance: at most 0.5 % of entries may differ, by at most one sample point (1/S^2),
    for float rounding at grazing rays."""
    n1, n2, S = 7, 5, 3
    h = T.generate_height_map(3, (n2 * 4, n1 * 4), beta=1.8)
    base = T.visibility_fraction(T.make_terrain(h, CELL, FINE), samples_per_cell=S)
    assert 0.05 < (base < 1).mean() and (base > 0).mean() > 0.2  # some occlusion, some sight
    cases = [
        (h[:, ::-1], lambda a, b: (a, n1 - 1 - b)),
        (h[::-1], lambda a, b: (n2 - 1 - a, b)),
        (h[::-1, ::-1], lambda a, b: (n2 - 1 - a, n1 - 1 - b)),
    ]
    for hm, fn in cases:
        P = _perm(n1, n2, fn)
        fm = T.visibility_fraction(T.make_terrain(hm, CELL, FINE), samples_per_cell=S)
        d = np.abs(fm[np.ix_(P, P)] - base)
        assert d.max() <= 1.0 / S**2 + 1e-6 and (d > 0).mean() <= 0.005


def test_transpose_on_square_grid():
    n, S = 6, 2
    h = T.generate_height_map(5, (n * 4, n * 4), beta=1.8)
    base = T.visibility_fraction(T.make_terrain(h, CELL, FINE), samples_per_cell=S)
    P = _perm(n, n, lambda a, b: (b, a))
    ft = T.visibility_fraction(T.make_terrain(h.T, CELL, FINE), samples_per_cell=S)
    d = np.abs(ft[np.ix_(P, P)] - base)
    assert d.max() <= 1.0 / S**2 + 1e-6 and (d > 0).mean() <= 0.005


def test_hill_occludes_behind_not_from_top():
    """A 10 m cone (radius 60 m, slope 1/6) at the centre of a 9 x 9 field of 20 m cells."""
    n = 9
    i, j = np.mgrid[0 : n * 4, 0 : n * 4]
    x, y = (j + 0.5) * FINE - CELL / 2, (i + 0.5) * FINE - CELL / 2  # pixel centres, metres
    r = np.hypot(x - 4 * CELL, y - 4 * CELL)
    h = 10.0 * np.clip(1 - r / 60.0, 0, None)
    ter = T.make_terrain(h, CELL, FINE)
    frac = T.visibility_fraction(ter, observer_height=2.0)
    west, top = _cell(n, 4, 0), _cell(n, 4, 4)
    assert frac[west, _cell(n, 4, 8)] == 0.0 and frac[west, _cell(n, 4, 7)] == 0.0  # behind
    assert frac[_cell(n, 4, 8), west] == 0.0 and frac[_cell(n, 0, 4), _cell(n, 8, 4)] == 0.0
    assert frac[west, _cell(n, 4, 1)] == 1.0 and frac[west, _cell(n, 0, 0)] == 1.0  # own side
    np.testing.assert_array_equal(frac[top], 1.0)  # from the summit everything is in sight
    assert ((frac[west] > 0) & (frac[west] < 1)).any()  # cells half behind the flank
    # The same cone far taller than the eye: now the summit cannot see its own steep
    # flanks' feet (the line from 2 m above the top grazes into a 60 % slope).
    steep = T.visibility_fraction(T.make_terrain(6 * h, CELL, FINE), observer_height=2.0)
    assert steep[top].min() < 1.0


def test_matches_numpy_reference_and_range():
    """Against an independent float64 implementation of the documented definition.
    Tolerance: mean |diff| <= 0.01 and 99 % of entries equal (float32 vs float64 grazing)."""
    n1, n2, S, N = 5, 4, 2, 24
    h = T.generate_height_map(11, (n2 * 4, n1 * 4), beta=1.6)
    ter = T.make_terrain(h, CELL, FINE)
    frac = T.visibility_fraction(ter, observer_height=1.5, samples_per_cell=S, ray_steps=N)
    ref = _reference_fraction(ter, 1.5, S, N)
    assert (frac >= 0).all() and (frac <= 1).all()
    np.testing.assert_array_equal(np.diag(frac), 1.0)
    assert 0.05 < (ref < 1).mean()  # the reference sees occlusion on this map
    d = np.abs(frac - ref)
    assert d.mean() <= 0.01 and (d == 0).mean() >= 0.99


def test_taller_observer_sees_at_least_as_much():
    h = T.generate_height_map(2, (6 * 4, 6 * 4))
    ter = T.make_terrain(h, CELL, FINE)
    lo = T.visibility_fraction(ter, observer_height=1.0)
    hi = T.visibility_fraction(ter, observer_height=8.0)
    assert lo.mean() < hi.mean()
    # A higher eye on the same segment end: not a strict theorem per point (the segment
    # also turns), but on this map it holds for all but a few cells.
    assert (hi >= lo - 1e-6).mean() >= 0.98


# ---------------------------------------------------------------- cache


def test_visibility_matrix_cache(tmp_path, monkeypatch):
    h = T.generate_height_map(4, (4 * 4, 5 * 4))
    ter = T.make_terrain(h, CELL, FINE)
    calls = []
    real = T.visibility_fraction

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(T, "visibility_fraction", counting)
    v1 = T.visibility_matrix(ter, cache_dir=tmp_path, samples_per_cell=2)
    assert len(calls) == 1 and v1.dtype == bool and v1.shape == (20, 20)
    np.testing.assert_array_equal(v1, real(ter, samples_per_cell=2) >= 0.5)
    files = os.listdir(tmp_path)
    assert len(files) == 1 and files[0].endswith(".npz")  # no temporary left behind

    v2 = T.visibility_matrix(ter, cache_dir=tmp_path, samples_per_cell=2)
    assert len(calls) == 1  # hit: not recomputed
    np.testing.assert_array_equal(v1, v2)
    v3 = T.visibility_matrix(ter, visible_fraction=1.0, cache_dir=tmp_path, samples_per_cell=2)
    assert len(calls) == 1  # the threshold is applied to the cached fraction
    np.testing.assert_array_equal(v3, real(ter, samples_per_cell=2) >= 1.0)

    k = T.cache_key(ter, 2.0, samples_per_cell=2)
    assert k != T.cache_key(ter, 2.5, samples_per_cell=2)  # observer height
    assert k != T.cache_key(ter, 2.0, samples_per_cell=3)
    assert k != T.cache_key(ter, 2.0, samples_per_cell=2, ray_steps=17)
    assert k != T.cache_key(ter._replace(heights=h + 1e-9), 2.0, samples_per_cell=2)
    assert k != T.cache_key(T.make_terrain(h, 2 * CELL, 2 * FINE), 2.0, samples_per_cell=2)
    T.visibility_matrix(ter, observer_height=2.5, cache_dir=tmp_path, samples_per_cell=2)
    assert len(calls) == 2 and len(os.listdir(tmp_path)) == 2

    # A corrupt file is recomputed and replaced.
    path = tmp_path / files[0]
    path.write_bytes(b"not an npz")
    np.testing.assert_array_equal(
        T.visibility_matrix(ter, cache_dir=tmp_path, samples_per_cell=2), v1
    )
    assert len(calls) == 3
    T.visibility_matrix(ter, cache_dir=tmp_path, samples_per_cell=2)
    assert len(calls) == 3

    # Default folder: $NATS_JAX_CACHE/visibility.
    monkeypatch.setenv("NATS_JAX_CACHE", str(tmp_path / "root"))
    assert T.default_cache_dir() == str(tmp_path / "root" / "visibility")
    T.visibility_matrix(ter, samples_per_cell=2)
    assert len(calls) == 4 and len(os.listdir(tmp_path / "root" / "visibility")) == 1
