"""Terrain height maps and line-of-sight visibility between grid cells (model §2, occlusion).

A terrain is a fine height map (H, W) in metres over the same field as the coarse search
grid of `world.make_grid(n1, n2, cell_size)`. Each coarse cell covers `factor x factor`
fine pixels, `factor = cell_size / fine_size` (an integer), so H = n2 * factor and
W = n1 * factor.

Coordinates (metres), matching `world.Grid.xy`:

- coarse cell m = h*n1 + l has its centre at (x, y) = (l*cell_size, h*cell_size) and
  covers x in [(l - 1/2) cell_size, (l + 1/2) cell_size], likewise y;
- fine pixel (i, j) = (row, column) of the height map has its centre at
  x = (j + 1/2) fine_size - cell_size/2, y = (i + 1/2) fine_size - cell_size/2.
  Row index i grows with y, i.e. with h (north, model §2 direction d = 0): row 0 of the
  array is the southern edge of the field (the GeoTIFF loader flips north-up rasters).
- ground height between pixel centres is bilinear (edge pixels extend to the border).

`visibility_fraction` gives, for an observer standing at each cell centre with its eye
`observer_height` above the ground, the fraction of every other cell's area in line of
sight; `visibility_matrix` thresholds it into the bool vis[p, c] that
`world.fov_table(grid, visibility)` takes, with an on-disk cache.

NumPy for I/O and generation, JAX for the visibility computation (float32 throughout,
whatever the x64 setting).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nats_jax import world

CACHE_VERSION = 1  # bump when the visibility computation changes meaning
_CHUNK_ELEMS = 1 << 22  # ray samples per lax.map step (bounds peak memory to ~100 MB)


# ---------------------------------------------------------------- height maps


def generate_height_map(
    key_or_seed, shape_fine: tuple[int, int], relief_m: float = 21.0, beta: float = 2.0
) -> np.ndarray:
    """Seeded spectral fractal terrain: float64 (H, W) heights in metres, min 0, max relief_m.

    key_or_seed: int seed (NumPy PCG64) or a JAX PRNG key; the same seed gives the same map.
    shape_fine: (H, W) fine pixels (rows, columns).
    relief_m: max - min of the result, exactly (the paper's field spans 21 m).
    beta: spectral exponent of the *amplitude*, |F(f)| ~ 1 / |f|^beta, i.e. power spectral
        density ~ 1 / |f|^(2 beta). beta = 2 (the default) gives smooth rolling hills
        (Hurst exponent H = beta - 1 = 1); beta = 1.5 the rougher Brownian surface.

    White Gaussian noise is filtered in the Fourier domain on a grid twice the requested
    size and the requested window is cropped, so the map is not periodic (the FFT's torus
    does not wrap the east edge onto the west one). The mean (f = 0) is dropped. The
    result is rescaled linearly so that min == 0 and max == relief_m.
    """
    H, W = (int(s) for s in shape_fine)
    if H < 1 or W < 1:
        raise ValueError(f"shape_fine must be positive, got {shape_fine}")
    if relief_m < 0:
        raise ValueError(f"relief_m must be >= 0, got {relief_m}")
    PH, PW = 2 * H, 2 * W
    if isinstance(key_or_seed, (int, np.integer)):
        noise = np.random.default_rng(int(key_or_seed)).standard_normal((PH, PW))
    else:
        noise = np.asarray(jax.random.normal(key_or_seed, (PH, PW), dtype=jnp.float32), np.float64)
    fy = np.fft.fftfreq(PH)[:, None]
    fx = np.fft.rfftfreq(PW)[None, :]
    f = np.hypot(fy, fx)
    amp = np.zeros_like(f)
    amp[f > 0] = f[f > 0] ** (-float(beta))
    field = np.fft.irfft2(np.fft.rfft2(noise) * amp, s=(PH, PW))[:H, :W]
    lo, span = field.min(), field.max() - field.min()
    if relief_m == 0 or span == 0:
        return np.zeros((H, W))
    # (x - lo) / span maps max to exactly 1.0 (x / x == 1 in IEEE), min to 0.
    return (field - lo) / span * float(relief_m)


def _check_heights(h, where: str) -> np.ndarray:
    h = np.asarray(h)
    if h.ndim != 2:
        raise ValueError(f"{where}: height map must be 2-D (rows, columns), got shape {h.shape}")
    if not (np.issubdtype(h.dtype, np.floating) or np.issubdtype(h.dtype, np.integer)):
        raise ValueError(f"{where}: height map must be numeric, got dtype {h.dtype}")
    h = h.astype(np.float64)
    if not np.all(np.isfinite(h)):
        raise ValueError(
            f"{where}: height map holds {int((~np.isfinite(h)).sum())} "
            "non-finite values (NaN/inf or nodata); fill them first"
        )
    if h.size == 0:
        raise ValueError(f"{where}: height map is empty")
    return h


def load_height_map(path: str | os.PathLike) -> np.ndarray:
    """Read a height map: float64 (H, W) in metres, row 0 = southern edge (row grows with y).

    .npy: a 2-D numeric array, stored already in this orientation.
    .tif / .tiff: band 1 through rasterio (optional extra `nats_jax[geotiff]`); nodata
        pixels raise ValueError; a north-up raster (negative y pixel size, the usual
        GeoTIFF layout) is flipped so that row 0 is the south edge. The pixel size (the
        `fine_size` for make_terrain) is the raster's `res`; read it with rasterio.
    Raises ValueError for an unknown extension, a non-2-D array or non-finite values.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        return _check_heights(np.load(path, allow_pickle=False), path)
    if ext in (".tif", ".tiff"):
        try:
            import rasterio
        except ImportError as e:
            raise ImportError(
                "reading GeoTIFF height maps needs rasterio: pip install 'nats_jax[geotiff]' "
                "(or pip install rasterio), or convert the map to .npy"
            ) from e
        with rasterio.open(path) as src:
            band = src.read(1, masked=True)
            north_up = src.transform.e < 0
        if np.ma.is_masked(band):
            raise ValueError(
                f"{path}: {int(np.ma.count_masked(band))} nodata pixels; fill them first"
            )
        h = np.ma.getdata(band)
        if north_up:
            h = h[::-1]
        return _check_heights(np.ascontiguousarray(h), path)
    raise ValueError(f"{path}: unknown height-map extension {ext!r} (use .npy, .tif or .tiff)")


# ---------------------------------------------------------------- terrain


class Terrain(NamedTuple):
    """A fine height map over a coarse search grid.

    heights:   float64 (H, W) ground height in metres; row i grows with y (= h), column j
               with x (= l); H = n2 * factor, W = n1 * factor.
    fine_size: metres per fine pixel.
    n1, n2:    coarse grid columns and rows.
    cell_size: metres per coarse cell; factor = cell_size / fine_size is an integer, the
               fine pixels per coarse cell along each axis.
    """

    heights: np.ndarray
    fine_size: float
    n1: int
    n2: int
    cell_size: float

    @property
    def factor(self) -> int:
        return int(round(self.cell_size / self.fine_size))

    @property
    def M(self) -> int:
        return self.n1 * self.n2

    @property
    def grid(self) -> world.Grid:
        return world.make_grid(self.n1, self.n2, self.cell_size)


def make_terrain(heights, cell_size: float, fine_size: float, crop: bool = False) -> Terrain:
    """Terrain from a fine height map (H, W) metres, coarse cell_size and fine_size (metres).

    factor = cell_size / fine_size must be an integer (to 1e-9 relative). The grid is
    n2 = H / factor rows by n1 = W / factor columns; H and W must be multiples of factor,
    unless crop=True, which keeps the largest multiple from row 0 / column 0 (south-west).
    """
    h = _check_heights(heights, "make_terrain")
    cell_size, fine_size = float(cell_size), float(fine_size)
    if not (cell_size > 0 and fine_size > 0):
        raise ValueError(f"cell_size and fine_size must be > 0, got {cell_size}, {fine_size}")
    ratio = cell_size / fine_size
    factor = int(round(ratio))
    if factor < 1 or abs(ratio - factor) > 1e-9 * ratio:
        raise ValueError(f"cell_size / fine_size = {ratio:g} must be a positive integer")
    H, W = h.shape
    if crop:
        h = h[: H - H % factor, : W - W % factor]
        H, W = h.shape
        if H == 0 or W == 0:
            raise ValueError(f"height map {h.shape} smaller than one cell ({factor} px)")
    elif H % factor or W % factor:
        raise ValueError(
            f"height map shape {(H, W)} is not a multiple of factor {factor} "
            "(= cell_size / fine_size); pass crop=True to trim it"
        )
    return Terrain(np.ascontiguousarray(h), fine_size, W // factor, H // factor, cell_size)


# ---------------------------------------------------------------- visibility


def _default_steps(terrain: Terrain) -> int:
    """Ray samples so the longest ray (corner to far corner) is sampled once per pixel."""
    span = math.hypot(terrain.n1, terrain.n2) * terrain.cell_size
    return max(8, int(math.ceil(span / terrain.fine_size)))


def _resolve(terrain: Terrain, samples_per_cell, ray_steps, margin_m, tol_m):
    S = int(samples_per_cell)
    N = _default_steps(terrain) if ray_steps is None else int(ray_steps)
    margin = terrain.fine_size if margin_m is None else float(margin_m)
    if S < 1 or N < 1:
        raise ValueError(f"samples_per_cell and ray_steps must be >= 1, got {S}, {N}")
    return S, N, margin, float(tol_m)


@functools.partial(jax.jit, static_argnames=("n1", "n2", "samples", "steps", "batch"))
def _fraction_jax(
    hpad,
    cell_size,
    fine_size,
    observer_height,
    target_height,
    margin,
    tol,
    *,
    n1,
    n2,
    samples,
    steps,
    batch,
):
    """(M, M) float32 visible fraction; hpad is the (H+2, W+2) edge-padded height map."""
    f32 = jnp.float32
    Hp, Wp = hpad.shape
    flat = hpad.reshape(-1)
    cs, fs = cell_size.astype(f32), fine_size.astype(f32)

    def ground(x, y):  # bilinear height at metre coordinates (any shape)
        u = jnp.clip((x + 0.5 * cs) / fs + 0.5, 0.0, Wp - 1.0)  # +1 pad -1/2 centre
        v = jnp.clip((y + 0.5 * cs) / fs + 0.5, 0.0, Hp - 1.0)
        j0 = jnp.clip(jnp.floor(u), 0, Wp - 2).astype(jnp.int32)
        i0 = jnp.clip(jnp.floor(v), 0, Hp - 2).astype(jnp.int32)
        a, b = u - j0, v - i0
        k = i0 * Wp + j0
        h00, h01, h10, h11 = flat[k], flat[k + 1], flat[k + Wp], flat[k + Wp + 1]
        return (1 - b) * ((1 - a) * h00 + a * h01) + b * ((1 - a) * h10 + a * h11)

    M = n1 * n2
    hh, ll = jnp.divmod(jnp.arange(M, dtype=jnp.int32), n1)
    cx, cy = ll.astype(f32) * cs, hh.astype(f32) * cs  # (M,) cell centres
    off = ((jnp.arange(samples, dtype=f32) + 0.5) / samples - 0.5) * cs  # (S,) sub-grid
    tx = (cx[:, None, None] + off[None, None, :]).repeat(samples, 1).reshape(-1)  # (M*S*S,)
    ty = (cy[:, None, None] + off[None, :, None]).repeat(samples, 2).reshape(-1)
    tz = ground(tx, ty) + target_height.astype(f32)
    ez = ground(cx, cy) + observer_height.astype(f32)  # (M,) eye heights
    t = (jnp.arange(steps, dtype=f32) + 1) / (steps + 1)  # interior points of the segment

    def one_observer(p):
        ex, ey, z0 = cx[p], cy[p], ez[p]
        dx, dy, dz = tx - ex, ty - ey, tz - z0  # (T,)
        d = jnp.hypot(dx, dy)
        x = ex + t[None, :] * dx[:, None]  # (T, N)
        y = ey + t[None, :] * dy[:, None]
        z = z0 + t[None, :] * dz[:, None]
        s = t[None, :] * d[:, None]  # horizontal distance from the eye
        interior = (s >= margin) & (d[:, None] - s >= margin)
        blocked = interior & (z < ground(x, y) - tol)
        seen = ~jnp.any(blocked, axis=-1)  # (T,)
        return seen.reshape(M, samples * samples).astype(f32).mean(axis=-1)

    frac = jax.lax.map(one_observer, jnp.arange(M), batch_size=batch)
    return frac.at[jnp.arange(M), jnp.arange(M)].set(1.0)


def visibility_fraction(
    terrain: Terrain,
    observer_height: float = 2.0,
    samples_per_cell: int = 3,
    ray_steps: int | None = None,
    target_height: float = 0.0,
    margin_m: float | None = None,
    tol_m: float = 1e-3,
) -> np.ndarray:
    """Fraction of each cell's area in line of sight from each cell: float32 (M, M) in [0, 1].

    frac[p, c]: an observer's eye stands at cell p's centre, observer_height metres above
    the (bilinear) ground. Target points are the centres of a samples_per_cell x
    samples_per_cell regular sub-grid of cell c, each target_height metres above the
    ground there (0: the ground itself). A target point is visible iff at each of
    ray_steps evenly spaced interior points of the straight eye-target segment (t = k /
    (ray_steps + 1), k = 1..ray_steps) the segment is no lower than the ground minus tol_m
    metres. Points within margin_m horizontal metres of either end (default: one fine
    pixel) are not tested, so a point is not hidden by its own ground or the observer's.
    frac[p, c] is the visible share of c's sample points; frac[p, p] = 1 by convention.

    ray_steps default: ceil(field diagonal / fine_size), i.e. the longest ray is sampled
    about once per fine pixel (shorter rays more densely). Cost ~ M^2 S^2 ray_steps
    bilinear look-ups, computed in JAX (jit; vmapped over target points, lax.map over
    observers in batches of bounded memory).
    """
    S, N, margin, tol = _resolve(terrain, samples_per_cell, ray_steps, margin_m, tol_m)
    M = terrain.M
    batch = int(max(1, min(M, _CHUNK_ELEMS // (M * S * S * N))))
    hpad = jnp.asarray(np.pad(terrain.heights, 1, mode="edge"), jnp.float32)
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731 - traced scalars: no recompiles
    frac = _fraction_jax(
        hpad,
        f(terrain.cell_size),
        f(terrain.fine_size),
        f(observer_height),
        f(target_height),
        f(margin),
        f(tol),
        n1=terrain.n1,
        n2=terrain.n2,
        samples=S,
        steps=N,
        batch=batch,
    )
    return np.asarray(frac, np.float32)


def default_cache_dir() -> str:
    """$NATS_JAX_CACHE/visibility if set, else ~/.cache/nats_jax/visibility."""
    root = os.environ.get("NATS_JAX_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "nats_jax"
    )
    return os.path.join(root, "visibility")


def cache_key(
    terrain: Terrain,
    observer_height: float = 2.0,
    samples_per_cell: int = 3,
    ray_steps: int | None = None,
    target_height: float = 0.0,
    margin_m: float | None = None,
    tol_m: float = 1e-3,
) -> str:
    """sha256 hex of the height map bytes, sizes and every parameter of the fraction."""
    S, N, margin, tol = _resolve(terrain, samples_per_cell, ray_steps, margin_m, tol_m)
    h = np.ascontiguousarray(terrain.heights, np.float64)
    meta = dict(
        version=CACHE_VERSION,
        shape=list(h.shape),
        fine_size=float(terrain.fine_size),
        cell_size=float(terrain.cell_size),
        n1=int(terrain.n1),
        n2=int(terrain.n2),
        observer_height=float(observer_height),
        target_height=float(target_height),
        samples_per_cell=S,
        ray_steps=N,
        margin_m=margin,
        tol_m=tol,
    )
    dig = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    dig.update(h.tobytes())
    return dig.hexdigest()


def visibility_matrix(
    terrain: Terrain,
    observer_height: float = 2.0,
    visible_fraction: float = 0.5,
    cache_dir: str | os.PathLike | None = None,
    **kw,
) -> np.ndarray:
    """bool (M, M) vis[p, c] = visibility_fraction(terrain, observer_height, **kw)
    >= visible_fraction.

    The fraction (not the bool) is cached as `vis-<n1>x<n2>-<key>.npz` under cache_dir
    (default `default_cache_dir()`), key = `cache_key(terrain, observer_height, **kw)`;
    the threshold is applied after loading, so one file serves every visible_fraction.
    Files are written atomically (temporary file in the same folder, then os.replace);
    an unreadable or mismatching file is recomputed and overwritten.
    kw: samples_per_cell, ray_steps, target_height, margin_m, tol_m (see visibility_fraction).
    """
    return cached_fraction(terrain, observer_height, cache_dir, **kw) >= visible_fraction


def cached_fraction(
    terrain: Terrain,
    observer_height: float = 2.0,
    cache_dir: str | os.PathLike | None = None,
    **kw,
) -> np.ndarray:
    """float32 (M, M) `visibility_fraction` frac[p, c], cached on disk as described in
    `visibility_matrix` (which thresholds it)."""
    from nats_jax import store  # atomic .npz writer

    key = cache_key(terrain, observer_height, **kw)
    folder = os.fspath(cache_dir) if cache_dir is not None else default_cache_dir()
    path = os.path.join(folder, f"vis-{terrain.n1}x{terrain.n2}-{key[:40]}.npz")
    frac = None
    if os.path.exists(path):
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["key"]) == key and z["fraction"].shape == (terrain.M, terrain.M):
                    frac = z["fraction"]
        except Exception:  # corrupt or foreign file: recompute
            frac = None
    if frac is None:
        frac = visibility_fraction(terrain, observer_height, **kw)
        try:
            store.save_npz(path, fraction=np.asarray(frac, np.float32), key=np.array(key))
        except OSError as e:  # a cache folder that is a file, unwritable, a full disk
            _warn_no_cache(folder, e)
    return np.asarray(frac, np.float32)


_WARNED: set = set()  # cache folders warned of in this process


def _warn_no_cache(folder: str, e: OSError):
    """One line, once per folder: the visibility fractions are not kept on disk (the run
    goes on without the disk cache, as the compilation cache does)."""
    if folder not in _WARNED:
        _WARNED.add(folder)
        import sys

        print(
            f"nats_jax: warning: cannot write the visibility cache {folder} "
            f"({type(e).__name__}: {e.strerror or e}); running without it "
            f"(set NATS_JAX_CACHE to a writable folder)",
            file=sys.stderr,
        )


# ---------------------------------------------------------------- from a config


@functools.lru_cache(maxsize=8)
def fraction_for_spec(tspec) -> np.ndarray:
    """float32 (M, M) visibility fraction frac[p, c] (the share of cell c in sight from
    cell p) of a `types.TerrainSpec` (model §13's v(p, c); cached on disk)."""
    terrain = for_spec(tspec)[0]
    return cached_fraction(terrain, tspec.observer_height)


@functools.lru_cache(maxsize=8)
def for_spec(tspec) -> tuple[Terrain, np.ndarray]:
    """(Terrain, bool (M, M) visibility) of a `types.TerrainSpec` (cached in-process and
    on disk): a generated map of the grid's size, or a loaded one (cropped to whole cells)."""
    factor = int(round(tspec.cell_size / tspec.fine_size))
    if tspec.kind == "generated":
        heights = generate_height_map(
            tspec.seed, (tspec.n2 * factor, tspec.n1 * factor), relief_m=tspec.relief_m
        )
        terrain = make_terrain(heights, tspec.cell_size, tspec.fine_size, crop=True)
    else:
        terrain = file_terrain(tspec.path, tspec.n1, tspec.n2, tspec.cell_size, tspec.fine_size)
    vis = visibility_matrix(terrain, tspec.observer_height, tspec.visible_fraction)
    return terrain, vis


@functools.lru_cache(maxsize=8)
def file_terrain(path: str, n1: int, n2: int, cell_size: float, fine_size: float) -> Terrain:
    """The terrain of a height-map file for an n1 x n2 grid of cell_size cells (cropped
    to whole cells). Every problem with the file (missing, a folder, unreadable, not
    2-D, non-finite heights, wrong size) raises ValueError with a one-line message."""
    try:
        heights = load_height_map(path)
    except (OSError, ImportError) as e:
        raise ValueError(f"{path}: cannot read the height map ({e})") from None
    except ValueError as e:  # np.load's own complaints do not name the file
        raise ValueError(str(e) if path in str(e) else f"{path}: {e}") from None
    terrain = make_terrain(heights, cell_size, fine_size, crop=True)
    if (terrain.n1, terrain.n2) != (n1, n2):
        raise ValueError(
            f"{path}: height map {heights.shape} at fine_size {fine_size} m "
            f"gives a {terrain.n1} x {terrain.n2} grid of {cell_size} m cells; "
            f"grid.n1 x grid.n2 is {n1} x {n2}"
        )
    return terrain
