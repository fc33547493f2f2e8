"""Depth-aware detector noise model: a monotone variance curve fitted to samples (model §7).

A true target (signal ``mu_s``) read at distance ``d`` gives a detector confidence

    c = clip(mu_s - |n|, 0, mu_s),    n ~ N(0, var(d))        (model §2, one-sided noise)

so ``r = mu_s - c`` is half-normal with scale ``sqrt(var(d))``, censored at ``mu_s``:
``c`` has density ``2 N(mu_s - c; 0, var(d))`` on ``(0, mu_s]`` and a point mass
``P(c = 0) = P(|n| >= mu_s) = 2 (1 - Phi(mu_s / sqrt(var(d))))`` at 0.  (The upper clip
never acts: ``mu_s - |n| <= mu_s``.)  The paper (Claim 1, Fig. 5) measures exactly this
for YOLOv3: confidence on true objects declines, and spreads, with distance.

Variance curve (distance ``d`` in metres, ``d >= 0``)::

    var(d) = exp(log_floor) + exp(log_scale) * d ** exp(log_power)

i.e. ``floor + scale * d**power`` with ``floor, scale, power > 0``.  Every parameter
value gives a positive curve that is strictly increasing on ``d > 0`` (its derivative
``scale * power * d**(power - 1)`` is positive), so the fit cannot leave the monotone
family.  ``floor`` is the variance at the camera, ``power`` the growth rate: the model §2
default bands ``sigma2 * (1, 4, 9)`` at rows 1, 2, 3 are ``power = 2``,
``scale = sigma2 / cell_size**2`` and a negligible floor (`from_design`).  The fit runs
on distances divided by a reference distance (better conditioned: ``log_scale`` and
``log_power`` are otherwise strongly correlated) and converts back exactly.

API
---
``VarianceParams``, ``make_params``, ``from_design``, ``variance``,
``log_prob`` / ``neg_log_likelihood``, ``confidence_moments``, ``fit`` (optax adam in
one jitted ``lax.scan``), ``log_variance_se`` (Fisher-information standard errors),
``band_variances`` (variances of the FOV rows, model §7) and ``to_sigma2_band_scale``
(the same as the config's ``noise.sigma2`` / ``noise.band_scale``), ``load_samples`` /
``save_samples`` (CSV ``distance,confidence``), ``generate_samples`` (synthetic data from
a known curve) and ``plot_fit``.

Command line
------------
The demo file ``data/detector_samples.csv`` (2,000 samples over 0-120 m; a Fig.-5-like
curve ``var(d) = 0.004 + 1.0103e-4 * d**1.7``: noise standard deviation rising from ~0.06
at the camera to ~0.59 at 120 m, mean confidence falling from ~0.95 to ~0.55, 9 % of the
readings at 120 m clipped to 0) was made with::

    python -m nats_jax.noise_model generate data/detector_samples.csv --n 2000 --seed 5 \\
        --floor 0.004 --var-at 120 0.35 --power 1.7 --d-range 0 120

The field experiments' file ``data/detector_samples_field.csv`` (a milder curve
``var(d) = 0.002 + 6.1e-6 * d**2``, noise standard deviation ~0.23 at 90 m) was made
with::

    python -m nats_jax.noise_model generate data/detector_samples_field.csv --n 2000 \\
        --seed 7 --floor 0.002 --var-at 120 0.09 --power 2 --d-range 0 120

Either file is fitted (band variances for 30 m cells, and a figure) with::

    python -m nats_jax.noise_model fit data/detector_samples.csv --cell-size 30 --plot fit.png
"""

from __future__ import annotations

import argparse
import csv
import functools
import math
import os
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.scipy.special import log_ndtr, ndtr

__all__ = [
    "VarianceParams",
    "FitInfo",
    "make_params",
    "from_design",
    "variance",
    "log_prob",
    "neg_log_likelihood",
    "confidence_moments",
    "fit",
    "log_variance_se",
    "band_variances",
    "to_sigma2_band_scale",
    "load_samples",
    "save_samples",
    "generate_samples",
    "plot_fit",
]

_LOG2 = math.log(2.0)
_LOG_2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------------------
# The curve
# ---------------------------------------------------------------------------------------
class VarianceParams(NamedTuple):
    """var(d) = exp(log_floor) + exp(log_scale) * d ** exp(log_power), d in metres."""

    log_floor: float  # log of the variance at d = 0
    log_scale: float  # log of the coefficient of d**power (units: variance / m**power)
    log_power: float  # log of the growth exponent (power = 2: quadratic, as model §2's bands)

    @property
    def floor(self) -> float:
        return float(np.exp(self.log_floor))

    @property
    def scale(self) -> float:
        return float(np.exp(self.log_scale))

    @property
    def power(self) -> float:
        return float(np.exp(self.log_power))


def make_params(floor: float, scale: float, power: float) -> VarianceParams:
    """Curve ``floor + scale * d**power`` from natural values (all > 0)."""
    for name, v in (("floor", floor), ("scale", scale), ("power", power)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"make_params: {name} must be a finite number > 0, got {v!r}")
    return VarianceParams(math.log(floor), math.log(scale), math.log(power))


def curve_through(var_at: float, d_at: float, floor: float, power: float) -> VarianceParams:
    """The curve with the given floor and power that passes through ``var(d_at) = var_at``."""
    if not (d_at > 0 and var_at > floor):
        raise ValueError(
            f"curve_through: need d_at > 0 and var_at > floor, got "
            f"d_at={d_at!r}, var_at={var_at!r}, floor={floor!r}"
        )
    return make_params(floor, (var_at - floor) / d_at**power, power)


def from_design(
    sigma2: float = 0.005, cell_size: float = 1.0, rel_floor: float = 1e-9
) -> VarianceParams:
    """The default bands of model §2 as a curve: ``var(r * cell_size) = sigma2 * r**2``.

    (A floor of ``rel_floor * sigma2`` keeps every parameter finite.)"""
    return make_params(rel_floor * sigma2, sigma2 / cell_size**2, 2.0)


def _pow(d, power):
    """d ** power for d >= 0 with finite gradients at d = 0 (0 ** p = 0 for p > 0)."""
    tiny = jnp.finfo(jnp.result_type(d)).tiny
    safe = jnp.maximum(d, tiny)
    return jnp.where(d > 0, jnp.exp(power * jnp.log(safe)), 0.0)


def variance(params: VarianceParams, d) -> jax.Array:
    """var(d) of the curve at distances ``d`` (metres, any shape)."""
    d = jnp.asarray(d, jnp.result_type(float))
    return _variance(tuple(jnp.asarray(x, d.dtype) for x in params), d)


@jax.jit
def _variance(theta, d):
    lf, ls, lp = theta
    return jnp.exp(lf) + jnp.exp(ls) * _pow(d, jnp.exp(lp))


# ---------------------------------------------------------------------------------------
# Likelihood
# ---------------------------------------------------------------------------------------
@jax.jit
def _log_prob_var(var, c, mu_s):
    """Per-sample log likelihood of confidences c given variances var (mixed measure:
    Lebesgue on (0, mu_s] plus a unit atom at 0)."""
    r = mu_s - c
    lp_pos = _LOG2 - 0.5 * (_LOG_2PI + jnp.log(var)) - 0.5 * r * r / var
    lp_zero = _LOG2 + log_ndtr(-mu_s / jnp.sqrt(var))  # log P(|n| >= mu_s)
    return jnp.where(c > 0, lp_pos, lp_zero)


def log_prob(params: VarianceParams, d, c, mu_s: float = 1.0) -> jax.Array:
    """Per-sample log likelihood of confidences ``c`` of true objects at distances ``d``:
    ``log(2 N(mu_s - c; 0, var(d)))`` for ``c > 0``, ``log P(c = 0)`` for ``c == 0``."""
    f = jnp.result_type(float)
    return _log_prob_var(variance(params, d), jnp.asarray(c, f), mu_s)


def neg_log_likelihood(params: VarianceParams, d, c, mu_s: float = 1.0) -> float:
    """Total negative log likelihood (nats) of the samples under the curve."""
    return float(-jnp.sum(log_prob(params, d, c, mu_s)))


def confidence_moments(params: VarianceParams, d, mu_s: float = 1.0):
    """Exact mean and standard deviation of the clipped confidence ``c`` at ``d``, and
    the point mass P(c = 0).

    With clipping negligible (var << mu_s**2) these are the half-normal values
    ``mu_s - sqrt(2 var / pi)`` and ``sqrt(var (1 - 2/pi))``."""
    return _moments(variance(params, d), jnp.asarray(mu_s, jnp.result_type(float)))


@jax.jit
def _moments(var, mu_s):
    s = jnp.sqrt(var)
    a = mu_s / s
    phi = jnp.exp(-0.5 * a * a) / math.sqrt(2 * math.pi)
    p0 = 2.0 * ndtr(-a)
    # X = min(|n|, mu_s): E[X] and E[X^2] of the censored half-normal
    m1 = s * math.sqrt(2 / math.pi) * (1 - jnp.exp(-0.5 * a * a)) + mu_s * p0
    m2 = var * (2 * ndtr(a) - 1 - 2 * a * phi) + mu_s**2 * p0
    sd = jnp.sqrt(jnp.maximum(m2 - m1 * m1, 0.0))
    return mu_s - m1, sd, p0


# ---------------------------------------------------------------------------------------
# Input checks shared by the loader, the writer, the generator and the fit
# ---------------------------------------------------------------------------------------
def _check_arrays(d, c, mu_s, where: str):
    d = np.asarray(d, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    if d.ndim != 1 or c.ndim != 1 or d.shape != c.shape:
        raise ValueError(
            f"{where}: distance and confidence must be 1-D arrays of equal "
            f"length, got shapes {d.shape} and {c.shape}"
        )
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(c))):
        raise ValueError(f"{where}: distances and confidences must be finite")
    if np.any(d < 0):
        i = int(np.argmax(d < 0))
        raise ValueError(f"{where}: negative distance {d[i]!r} at sample {i}")
    bad = (c < 0) | (c > mu_s)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(f"{where}: confidence {c[i]!r} at sample {i} outside [0, {mu_s:g}]")
    return d, c


# ---------------------------------------------------------------------------------------
# Fit
# ---------------------------------------------------------------------------------------
class FitInfo(NamedTuple):
    nll: float  # total negative log likelihood at the fitted params (nats)
    mean_nll: float  # nll / n
    history: np.ndarray  # (steps,) mean nll before each adam step
    grad_norm: float  # norm of the mean-nll gradient at the end (internal coordinates)
    n: int  # samples
    n_zero: int  # samples at the point mass c == 0
    d_ref: float  # reference distance the fit ran in (metres)


def _moment_init(dn, c, mu_s) -> np.ndarray:
    """Starting point (internal coordinates, distance / d_ref) from per-bin mean (mu_s-c)^2
    (the per-bin variance MLE ignoring clipping): log-log regression for power and scale."""
    r2 = (mu_s - c) ** 2
    base = max(float(np.mean(r2)), 1e-8 * mu_s**2)
    nb = int(min(8, max(2, len(dn) // 25)))
    edges = np.quantile(dn, np.linspace(0, 1, nb + 1))
    idx = np.clip(np.searchsorted(edges, dn, side="right") - 1, 0, nb - 1)
    xs, ys = [], []
    for b in range(nb):
        m = idx == b
        if m.sum() >= 3 and np.mean(dn[m]) > 0:
            xs.append(np.log(np.mean(dn[m])))
            ys.append(np.log(max(float(np.mean(r2[m])), 1e-6 * base)))
    power, scale = 2.0, base
    if len(xs) >= 2 and np.ptp(xs) > 0:
        slope, icpt = np.polyfit(xs, ys, 1)
        power, scale = float(np.clip(slope, 0.25, 4.0)), float(np.exp(icpt))
    floor = 0.1 * max(min(np.exp(ys)) if ys else base, 1e-6 * base)
    return np.log(np.array([floor, scale, power]))


@functools.partial(jax.jit, static_argnames=("steps", "learning_rate"))
def _adam_fit(theta0, dn, c, mu_s, *, steps: int, learning_rate: float):
    """Minimise the mean nll over theta = (log_floor, log_scale_n, log_power) (distance
    in units of d_ref) with adam; cosine-decayed step size. Returns theta, history, |g|."""

    def loss(theta):
        var = jnp.exp(theta[0]) + jnp.exp(theta[1]) * _pow(dn, jnp.exp(theta[2]))
        return -jnp.mean(_log_prob_var(var, c, mu_s))

    sched = optax.cosine_decay_schedule(learning_rate, steps, alpha=0.01)
    opt = optax.adam(sched)
    grad = jax.value_and_grad(loss)

    def step(carry, _):
        theta, state = carry
        val, g = grad(theta)
        upd, state = opt.update(g, state, theta)
        return (optax.apply_updates(theta, upd), state), val

    (theta, _), hist = jax.lax.scan(step, (theta0, opt.init(theta0)), None, length=steps)
    return theta, hist, jnp.linalg.norm(jax.grad(loss)(theta))


def _to_metres(theta, d_ref) -> VarianceParams:
    lf, ls_n, lp = (float(x) for x in np.asarray(theta, np.float64))
    return VarianceParams(lf, ls_n - math.exp(lp) * math.log(d_ref), lp)


def _to_internal(params: VarianceParams, d_ref) -> np.ndarray:
    lf, ls, lp = (float(x) for x in params)
    return np.array([lf, ls + math.exp(lp) * math.log(d_ref), lp])


def fit(
    d,
    c,
    mu_s: float = 1.0,
    steps: int = 1500,
    learning_rate: float = 0.05,
    init: VarianceParams | None = None,
) -> tuple[VarianceParams, FitInfo]:
    """Maximum-likelihood fit of the variance curve to confidences ``c`` of true objects at
    distances ``d`` (metres), under the one-sided clipped Gaussian model.

    ``steps`` adam steps (one jitted ``lax.scan``) at peak rate ``learning_rate``,
    cosine-decayed to 1 %, on the log-parameters with distances divided by
    ``d_ref = max(d)``.  ``init`` defaults to a moment estimate from the data, so the
    result is a deterministic function of the inputs.  Returns (params, FitInfo)."""
    d, c = _check_arrays(d, c, mu_s, "fit")
    if len(d) < 3:
        raise ValueError(f"fit: need at least 3 samples for 3 parameters, got {len(d)}")
    if not np.any(d > 0):
        raise ValueError("fit: all distances are 0; the curve's growth is not identifiable")
    if steps < 1:
        raise ValueError(f"fit: steps must be >= 1, got {steps}")
    d_ref = float(np.max(d))
    f = jnp.result_type(float)
    dn = d / d_ref
    theta0 = _moment_init(dn, c, mu_s) if init is None else _to_internal(init, d_ref)
    theta, hist, gnorm = _adam_fit(
        jnp.asarray(theta0, f),
        jnp.asarray(dn, f),
        jnp.asarray(c, f),
        jnp.asarray(mu_s, f),
        steps=int(steps),
        learning_rate=float(learning_rate),
    )
    params = _to_metres(theta, d_ref)
    nll = neg_log_likelihood(params, d, c, mu_s)
    if not (np.all(np.isfinite(params)) and np.isfinite(nll)):
        # E.g. every confidence at mu_s: the likelihood grows without bound as the
        # variance shrinks to 0, and the fit runs off to NaN.
        raise ValueError(
            f"fit: no finite maximum-likelihood curve for these {len(d)} "
            f"samples (fitted {tuple(params)}); they need confidences below "
            f"{mu_s:g} at several distances"
        )
    return params, FitInfo(
        nll=nll,
        mean_nll=nll / len(d),
        history=np.asarray(hist),
        grad_norm=float(gnorm),
        n=len(d),
        n_zero=int(np.sum(c == 0)),
        d_ref=d_ref,
    )


def log_variance_se(params: VarianceParams, d, c, d_query, mu_s: float = 1.0) -> np.ndarray:
    """Asymptotic standard error of log var(d_query) at the MLE ``params`` fitted to
    (d, c): delta method on the inverse observed Fisher information (the Hessian of the
    total nll in the log-parameters).  Roughly the relative error of var(d_query)."""
    d, c = _check_arrays(d, c, mu_s, "log_variance_se")
    f = jnp.result_type(float)
    # Computed in the fit's internal coordinates (distance / d_ref), where the Fisher
    # matrix is well conditioned; log var(d_query) does not depend on the coordinates.
    d_ref = float(np.max(d)) if np.any(d > 0) else 1.0
    theta = jnp.asarray(_to_internal(params, d_ref), f)
    dq = jnp.atleast_1d(jnp.asarray(np.asarray(d_query, np.float64) / d_ref, f))
    return np.asarray(
        _log_variance_se(
            theta, jnp.asarray(d / d_ref, f), jnp.asarray(c, f), jnp.asarray(mu_s, f), dq
        )
    )


@jax.jit
def _log_variance_se(theta, d, c, mu_s, dq):
    def nll(th):
        return -jnp.sum(_log_prob_var(variance(VarianceParams(*th), d), c, mu_s))

    cov = jnp.linalg.inv(jax.hessian(nll)(theta))
    jac = jax.vmap(
        jax.grad(lambda th, x: jnp.log(variance(VarianceParams(*th), x))), in_axes=(None, 0)
    )(theta, dq)
    return jnp.sqrt(jnp.maximum(jnp.einsum("qi,ij,qj->q", jac, cov, jac), 0.0))


# ---------------------------------------------------------------------------------------
# Simulator hook (model §7)
# ---------------------------------------------------------------------------------------
def band_variances(
    params: VarianceParams, cell_size: float, depths: Sequence[float] = (1, 2, 3)
) -> jax.Array:
    """Noise variances of the FOV rows: var(depth * cell_size) for each row depth (cells),
    shape (len(depths),) = (3,) for the simulator's bands 0, 1, 2."""
    if not cell_size > 0:
        raise ValueError(f"band_variances: cell_size must be > 0, got {cell_size!r}")
    return variance(params, jnp.asarray(depths, jnp.result_type(float)) * cell_size)


def to_sigma2_band_scale(band_var) -> tuple[float, list[float]]:
    """Band variances as the config's (noise.sigma2, noise.band_scale): sigma2 = band 0's
    variance, band_scale = band_var / sigma2."""
    bv = np.asarray(band_var, np.float64)
    return float(bv[0]), [float(x) for x in bv / bv[0]]


# ---------------------------------------------------------------------------------------
# Samples: CSV I/O and a synthetic generator
# ---------------------------------------------------------------------------------------
def _parse_float(text: str, path, line: int, column: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(
            f"{path}: line {line}: {column}: could not parse {text.strip()!r} as a number"
        ) from None
    if not math.isfinite(v):
        raise ValueError(f"{path}: line {line}: {column}: {text.strip()!r} is not a finite number")
    return v


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def load_samples(path, mu_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Read (distance, confidence) samples from a CSV file.

    The first non-blank line is either a header naming (case-insensitively) the columns
    ``distance`` and ``confidence`` (other columns are ignored) or, when every field of it
    is a number, the first row of a headerless two-column file (distance, confidence).
    Blank lines and lines starting with ``#`` are skipped.  Any problem raises ValueError
    naming the file, the line and the problem.  Returns float64 arrays (d, c)."""
    rows = []
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        for fields in reader:
            blank = all(not x.strip() for x in fields)
            if blank or fields[0].lstrip().startswith("#"):
                continue
            rows.append((reader.line_num, [x.strip() for x in fields]))
    if not rows:
        raise ValueError(f"{path}: empty file: no header and no samples")
    first_line, first = rows[0]
    if all(_is_number(x) for x in first):
        if len(first) != 2:
            raise ValueError(
                f"{path}: line {first_line}: a headerless file needs exactly 2 "
                f"columns (distance, confidence), got {len(first)}"
            )
        width, i_d, i_c, data = 2, 0, 1, rows
    else:
        names = [x.lower() for x in first]
        missing = [k for k in ("distance", "confidence") if k not in names]
        if missing:
            raise ValueError(
                f"{path}: line {first_line}: header lacks column(s) "
                f"{', '.join(missing)} (found: {', '.join(first)})"
            )
        width, data = len(names), rows[1:]
        i_d, i_c = names.index("distance"), names.index("confidence")
        if not data:
            raise ValueError(f"{path}: empty file: a header but no samples")
    d = np.empty(len(data))
    c = np.empty(len(data))
    for k, (line, fields) in enumerate(data):
        if len(fields) != width:
            raise ValueError(f"{path}: line {line}: expected {width} fields, got {len(fields)}")
        dv = _parse_float(fields[i_d], path, line, "distance")
        cv = _parse_float(fields[i_c], path, line, "confidence")
        if dv < 0:
            raise ValueError(f"{path}: line {line}: negative distance {dv!r}")
        if not 0 <= cv <= mu_s:
            raise ValueError(f"{path}: line {line}: confidence {cv!r} outside [0, {mu_s:g}]")
        d[k], c[k] = dv, cv
    return d, c


def save_samples(path, d, c, mu_s: float = 1.0) -> None:
    """Write samples as CSV ``distance,confidence`` (17 significant digits, so
    `load_samples` reads back the same floats), atomically (`store.atomic`)."""
    from nats_jax import store

    d, c = _check_arrays(d, c, mu_s, f"save_samples({path})")
    store.atomic_text(
        os.fspath(path),
        "distance,confidence\n" + "".join(f"{a:.17g},{b:.17g}\n" for a, b in zip(d, c)),
    )


def generate_samples(
    seed: int,
    n: int,
    curve: VarianceParams | Callable,
    d_range: tuple[float, float] = (0.0, 120.0),
    mu_s: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """n synthetic samples: d ~ U(d_range), c = clip(mu_s - |n|, 0, mu_s), n ~ N(0, var(d)).

    ``curve`` is VarianceParams (evaluated in float64 NumPy) or any callable
    d -> var(d) (NumPy in, array out).  NumPy's PCG64 generator seeded with ``seed``: the
    same seed gives the same samples."""
    lo, hi = (float(x) for x in d_range)
    if not (0 <= lo <= hi and math.isfinite(hi)):
        raise ValueError(f"generate_samples: d_range must satisfy 0 <= lo <= hi, got {d_range!r}")
    if n < 0:
        raise ValueError(f"generate_samples: n must be >= 0, got {n}")
    rng = np.random.default_rng(seed)
    d = rng.uniform(lo, hi, size=n)
    if isinstance(curve, VarianceParams):  # float64 NumPy: samples do not depend on JAX
        var = curve.floor + curve.scale * d**curve.power
    else:
        var = np.asarray(curve(d), np.float64)
    if var.shape != d.shape or not np.all(np.isfinite(var) & (var >= 0)):
        raise ValueError(
            "generate_samples: the curve must give a finite variance >= 0 at every distance"
        )
    noise = np.sqrt(var) * rng.standard_normal(n)
    return d, np.clip(mu_s - np.abs(noise), 0.0, mu_s)


# ---------------------------------------------------------------------------------------
# Figure
# ---------------------------------------------------------------------------------------
def plot_fit(d, c, params: VarianceParams, path, mu_s: float = 1.0, bins: int = 12) -> None:
    """Two panels, saved as PNG: (left) 2-D histogram of the samples (distance vs
    confidence) with the fitted curve's mean confidence and a +-1 SD band (exact clipped
    moments; mu_s - sqrt(2 var / pi) when clipping is negligible); (right) the fitted
    variance vs distance, with per-distance-bin mean (mu_s - c)^2 (the bin's variance
    estimate ignoring clipping, +-1 standard error) as points."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d, c = _check_arrays(d, c, mu_s, "plot_fit")
    lo, hi = float(np.min(d)), float(np.max(d))
    grid = np.linspace(lo, hi, 200)
    mean, sd, _ = (np.asarray(x) for x in confidence_moments(params, grid, mu_s))
    var = np.asarray(variance(params, grid))

    fig = Figure(figsize=(10, 4), dpi=110)
    FigureCanvasAgg(fig)
    ax0, ax1 = fig.subplots(1, 2)
    h = ax0.hist2d(
        d,
        c,
        bins=(40, 25),
        range=((lo, hi if hi > lo else lo + 1), (0, mu_s)),
        cmap="Greys",
        cmin=1,
    )
    fig.colorbar(h[3], ax=ax0, label="samples")
    ax0.plot(grid, mean, color="tab:red", label="fitted mean confidence")
    band = (np.clip(mean - sd, 0, mu_s), np.clip(mean + sd, 0, mu_s))
    ax0.fill_between(grid, *band, color="tab:red", alpha=0.1, linewidth=0)
    for k, y in enumerate(band):
        ax0.plot(grid, y, color="tab:red", ls="--", lw=1, label="$\\pm$1 SD" if k == 0 else None)
    ax0.set_xlabel("distance (m)")
    ax0.set_ylabel("detector confidence")
    ax0.set_ylim(-0.02 * mu_s, 1.02 * mu_s)
    ax0.legend(loc="lower left", fontsize=8)

    edges = np.linspace(lo, hi, bins + 1)
    idx = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, bins - 1)
    r2 = (mu_s - c) ** 2
    xs, ms, ses = [], [], []
    for b in range(bins):
        m = idx == b
        if m.sum() >= 2:
            xs.append(float(np.mean(d[m])))
            ms.append(float(np.mean(r2[m])))
            ses.append(float(np.std(r2[m]) / math.sqrt(m.sum())))
    ax1.plot(
        grid,
        var,
        color="tab:blue",
        label=f"fit: {params.floor:.3g} + {params.scale:.3g} d^{params.power:.3g}",
    )
    ax1.errorbar(
        xs,
        ms,
        yerr=ses,
        fmt="o",
        color="k",
        ms=3,
        capsize=2,
        label="per-bin mean $(\\mu_s - c)^2$ (ignores clipping)",
    )
    ax1.set_xlabel("distance (m)")
    ax1.set_ylabel("noise variance")
    ax1.legend(loc="upper left", fontsize=8)
    for ax in (ax0, ax1):
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"one-sided detector noise model, {len(d)} samples ({int(np.sum(c == 0))} at c = 0)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, format="png")


# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------
def main(argv=None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m nats_jax.noise_model", description=__doc__.split("\n")[0]
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="write synthetic samples from a known curve")
    g.add_argument("out")
    g.add_argument("--n", type=int, default=2000)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--floor", type=float, default=0.004)
    g.add_argument("--var-at", type=float, nargs=2, default=(120.0, 0.35), metavar=("D", "VAR"))
    g.add_argument("--power", type=float, default=1.7)
    g.add_argument("--d-range", type=float, nargs=2, default=(0.0, 120.0), metavar=("LO", "HI"))
    g.add_argument("--mu-s", type=float, default=1.0)
    f = sub.add_parser("fit", help="fit a curve to a CSV and print band variances")
    f.add_argument("csv")
    f.add_argument("--cell-size", type=float, default=30.0)
    f.add_argument("--mu-s", type=float, default=1.0)
    f.add_argument("--steps", type=int, default=1500)
    f.add_argument("--plot", default=None)
    a = p.parse_args(argv)
    if a.cmd == "generate":
        curve = curve_through(a.var_at[1], a.var_at[0], a.floor, a.power)
        d, c = generate_samples(a.seed, a.n, curve, tuple(a.d_range), a.mu_s)
        save_samples(a.out, d, c, a.mu_s)
        print(
            f"wrote {a.n} samples to {a.out} (curve {curve.floor:g} + {curve.scale:.6g} "
            f"d^{curve.power:g}; {int(np.sum(c == 0))} at c = 0)"
        )
        return
    d, c = load_samples(a.csv, a.mu_s)
    params, info = fit(d, c, a.mu_s, steps=a.steps)
    bv = np.asarray(band_variances(params, a.cell_size))
    se = log_variance_se(params, d, c, np.array([1.0, 2.0, 3.0]) * a.cell_size, a.mu_s)
    sigma2, scale = to_sigma2_band_scale(bv)
    print(
        f"{info.n} samples ({info.n_zero} at c = 0), nll {info.nll:.3f} "
        f"(mean {info.mean_nll:.5f}), |grad| {info.grad_norm:.2e}"
    )
    print(f"var(d) = {params.floor:.6g} + {params.scale:.6g} * d^{params.power:.6g}")
    for r, (v, s) in enumerate(zip(bv, se), start=1):
        print(f"  row {r} (d = {r * a.cell_size:g} m): var {v:.6g}  (+-{100 * s:.1f}% s.e.)")
    print(f"noise.sigma2={sigma2:.6g} noise.band_scale=[{', '.join(f'{x:.4g}' for x in scale)}]")
    if a.plot:
        from nats_jax import store

        store.atomic(a.plot, lambda tmp: plot_fit(d, c, params, tmp, a.mu_s))
        print(f"figure: {a.plot}")


if __name__ == "__main__":
    main()
