"""Tests for nats_jax/noise_model.py: the depth-aware one-sided noise model (model §2, 7).

Tolerances come from the sample sizes.  For n half-normal readings the variance MLE has
relative standard error sqrt(2 / n); a 3-parameter curve fitted to 5,000 samples over
0-120 m has a pointwise Fisher standard error of log var(d) of 2-5 % for 20 <= d <= 120 m
(`log_variance_se`; asserted below to be < 5 %).  The recovery bound of 15 % is therefore
at least 3 standard errors at every checked distance (a correct estimator fails it with
probability < 0.3 % per point) and each point is also held to 4 of its own standard
errors, while the mistakes it guards against are far bigger: a fit that ignores the point
mass at c = 0 is off by 28-50 % at long range (checked), a variance off by a factor 2
costs ~0.15 nats per sample, ~770 nats over 5,000 samples (checked against 300).
"""

from __future__ import annotations

import math
import os

import jax.numpy as jnp
import matplotlib.image
import numpy as np
import pytest

from nats_jax import noise_model as nm

N = 5000
D_RANGE = (0.0, 120.0)
Q_DIST = np.array([20.0, 40.0, 60.0, 80.0, 100.0, 120.0])  # where recovery is checked
REL_TOL = 0.15
# Fig.-5-like curve (the demo file's): var 0.004 at 0 m rising to 0.35 at 120 m.
TRUE = nm.curve_through(0.35, 120.0, 0.004, 1.7)
# Heavy clipping: var 1.5 at 120 m, so P(c = 0) there is 2 (1 - Phi(1 / 1.22)) = 0.41.
CLIPPED = nm.curve_through(1.5, 120.0, 0.01, 2.0)


def _var(p, d):
    return np.asarray(nm.variance(p, d), np.float64)


@pytest.fixture(scope="module")
def fitted():
    d, c = nm.generate_samples(11, N, TRUE, D_RANGE)
    params, info = nm.fit(d, c)
    return d, c, params, info


@pytest.fixture(scope="module")
def fitted_clipped():
    d, c = nm.generate_samples(12, N, CLIPPED, D_RANGE)
    params, info = nm.fit(d, c)
    return d, c, params, info


# ---------------------------------------------------------------------------------------
# The curve
# ---------------------------------------------------------------------------------------
def test_variance_positive_and_strictly_increasing_for_any_params():
    rng = np.random.default_rng(0)
    d = np.linspace(0.0, 300.0, 601)
    for _ in range(50):
        p = nm.VarianceParams(*rng.uniform([-12, -15, -1.5], [0, 0, 1.5]))
        v = _var(p, d)
        assert np.all(v > 0) and np.all(np.isfinite(v))
        assert np.all(np.diff(v) > 0), p
        assert v[0] == pytest.approx(p.floor, rel=1e-5)  # var(0) = floor (no 0 ** p NaN)


def test_variance_gradient_finite_at_zero_distance():
    import jax

    g = jax.grad(lambda th: nm.variance(nm.VarianceParams(*th), 0.0))(jnp.array([-5.0, -3.0, 0.3]))
    assert np.all(np.isfinite(np.asarray(g)))


def test_from_design_reproduces_default_bands():
    for cell in (1.0, 30.0):
        p = nm.from_design(0.005, cell)
        bv = np.asarray(nm.band_variances(p, cell))
        np.testing.assert_allclose(bv, 0.005 * np.array([1.0, 4.0, 9.0]), rtol=1e-5)
        sigma2, scale = nm.to_sigma2_band_scale(bv)
        assert sigma2 == pytest.approx(0.005, rel=1e-5)
        np.testing.assert_allclose(scale, [1.0, 4.0, 9.0], rtol=1e-5)


def test_band_variances_shape_and_values():
    bv = nm.band_variances(TRUE, 30.0)
    assert bv.shape == (3,)
    np.testing.assert_allclose(np.asarray(bv), _var(TRUE, [30.0, 60.0, 90.0]), rtol=1e-6)
    # Closed form 0.004 + scale * (30 r) ** 1.7, scale = 0.346 / 120 ** 1.7.
    expect = [0.004 + 0.346 * (30.0 * r / 120.0) ** 1.7 for r in (1, 2, 3)]
    np.testing.assert_allclose(np.asarray(bv), expect, rtol=1e-5)
    assert np.all(np.diff(np.asarray(bv)) > 0)
    assert nm.band_variances(TRUE, 10.0, depths=(1, 2, 3, 4, 5)).shape == (5,)
    with pytest.raises(ValueError, match="cell_size"):
        nm.band_variances(TRUE, 0.0)


def test_make_params_rejects_non_positive():
    with pytest.raises(ValueError, match="power"):
        nm.make_params(0.01, 1e-4, 0.0)
    with pytest.raises(ValueError, match="floor"):
        nm.make_params(-1.0, 1e-4, 2.0)


# ---------------------------------------------------------------------------------------
# Likelihood and moments
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("var", [0.004, 0.1, 1.5, 10.0])
def test_likelihood_is_a_probability_with_point_mass(var):
    """Density over (0, mu_s] plus the atom at 0 integrates to 1 (a wrong atom, e.g.
    1 - Phi instead of 2 (1 - Phi), or a density without the factor 2, does not)."""
    p = nm.make_params(var / 2, var / 2, 1.0)  # var(1 m) = var
    c = np.linspace(0.0, 1.0, 200001)[1:]
    dens = np.exp(np.asarray(nm.log_prob(p, np.ones_like(c), c), np.float64))
    mass = float(np.sum(0.5 * (dens[1:] + dens[:-1]) * np.diff(c)) + dens[0] * c[0])
    p0 = float(np.exp(nm.log_prob(p, 1.0, 0.0)))
    assert p0 == pytest.approx(math.erfc(1.0 / math.sqrt(2 * var)), rel=1e-4)
    assert mass + p0 == pytest.approx(1.0, abs=2e-4)


def test_confidence_moments_match_samples():
    """Exact clipped mean / SD / P(c = 0) against 40,000 draws at one distance (4 SE)."""
    for curve in (TRUE, CLIPPED):
        n = 40_000
        _, c = nm.generate_samples(3, n, curve, (110.0, 110.0))
        mean, sd, p0 = (float(x) for x in nm.confidence_moments(curve, 110.0))
        assert abs(c.mean() - mean) < 4 * sd / math.sqrt(n)
        # The SD's SE is ~ sd / sqrt(2 n) for a normal; x2 slack for the skew and the atom.
        assert abs(c.std() - sd) < 2 * 4 * sd / math.sqrt(2 * n)
        assert abs(np.mean(c == 0) - p0) < 4 * math.sqrt(p0 * (1 - p0) / n) + 1e-9
    # With negligible clipping the mean is the half-normal mu_s - sqrt(2 var / pi).
    v = float(_var(TRUE, 10.0))
    assert float(nm.confidence_moments(TRUE, 10.0)[0]) == pytest.approx(
        1 - math.sqrt(2 * v / math.pi), rel=1e-5
    )


# ---------------------------------------------------------------------------------------
# Fit
# ---------------------------------------------------------------------------------------
def _check_recovery(d, c, params, truth):
    rel = _var(params, Q_DIST) / _var(truth, Q_DIST) - 1
    se = nm.log_variance_se(params, d, c, Q_DIST)
    assert np.all(se < 0.05), se  # so REL_TOL >= 3 SE everywhere
    assert np.all(np.abs(rel) < REL_TOL), rel
    assert np.all(np.abs(np.log1p(rel)) < 4 * se), (rel, se)


def test_fit_recovers_known_curve(fitted):
    d, c, params, info = fitted
    _check_recovery(d, c, params, TRUE)
    assert params.power == pytest.approx(TRUE.power, rel=0.2)
    assert info.n == N and info.history.shape == (1500,)
    assert info.grad_norm < 1e-4
    assert info.history[-1] == pytest.approx(info.mean_nll, abs=1e-4)
    assert info.history[-1] < info.history[0]


def test_fitted_curve_monotone(fitted):
    _, _, params, _ = fitted
    v = _var(params, np.linspace(0.0, 200.0, 801))
    assert np.all(v > 0) and np.all(np.diff(v) > 0)


def test_fit_likelihood_beats_truth_and_wrong_curves(fitted):
    d, c, params, info = fitted
    nll_fit = info.nll
    assert nll_fit == pytest.approx(nm.neg_log_likelihood(params, d, c), abs=1e-3)
    nll_true = nm.neg_log_likelihood(TRUE, d, c)
    # MLE: at least as good as the truth (0.5 nat margin for float32 / optimisation);
    # 2 (nll_true - nll_fit) ~ chi2(3), so far below 10 unless the likelihood is off.
    assert nll_fit <= nll_true + 0.5
    assert nll_true - nll_fit < 10.0
    doubled = TRUE._replace(
        log_floor=TRUE.log_floor + math.log(2), log_scale=TRUE.log_scale + math.log(2)
    )  # var x 2 everywhere
    flat = nm.make_params(float(np.mean((1 - c) ** 2)), 1e-12, 1.0)  # constant variance
    quadratic_design = nm.from_design(0.005, 1.0)  # default bands read as metres: far too big
    for wrong in (doubled, flat, quadratic_design):
        assert nm.neg_log_likelihood(wrong, d, c) - nll_fit > 300.0


def test_fit_is_deterministic_and_init_independent(fitted):
    d, c, params, _ = fitted
    again, _ = nm.fit(d, c)
    assert again == params
    far, _ = nm.fit(d, c, init=nm.make_params(0.1, 1e-2, 0.5))
    np.testing.assert_allclose(_var(far, Q_DIST), _var(params, Q_DIST), rtol=0.01)


def test_fit_handles_point_mass_at_zero(fitted_clipped):
    d, c, params, info = fitted_clipped
    far = d > 100.0
    assert info.n_zero == int(np.sum(c == 0)) and np.mean(c[far] == 0) > 0.25
    _check_recovery(d, c, params, CLIPPED)
    # The model's atom matches the observed share of zeros at long range (4 SE).
    p0 = np.asarray(nm.confidence_moments(params, d[far])[2]).mean()
    assert abs(np.mean(c[far] == 0) - p0) < 4 * math.sqrt(p0 * (1 - p0) / far.sum())
    # Without the atom the same data mislead: the per-bin variance estimate mean(r^2)
    # and a fit that reads the zeros as ordinary readings are both far too low there.
    true_far = _var(CLIPPED, d[far]).mean()
    assert np.mean((1 - c[far]) ** 2) < 0.8 * true_far
    naive, _ = nm.fit(d, np.where(c == 0, 1e-7, c))
    assert _var(naive, 120.0) < (1 - 2 * REL_TOL) * _var(CLIPPED, 120.0)


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="at least 3"):
        nm.fit([1.0, 2.0], [0.9, 0.8])
    with pytest.raises(ValueError, match="negative distance"):
        nm.fit([1.0, -2.0, 3.0], [0.9, 0.8, 0.7])
    with pytest.raises(ValueError, match="outside"):
        nm.fit([1.0, 2.0, 3.0], [0.9, 1.2, 0.7])
    with pytest.raises(ValueError, match="equal"):
        nm.fit([1.0, 2.0, 3.0], [0.9, 0.8])


# ---------------------------------------------------------------------------------------
# Generator
# ---------------------------------------------------------------------------------------
def test_generator_deterministic_by_seed():
    a = nm.generate_samples(7, 500, TRUE, D_RANGE)
    b = nm.generate_samples(7, 500, TRUE, D_RANGE)
    other = nm.generate_samples(8, 500, TRUE, D_RANGE)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], other[1])
    d, c = a
    assert d.min() >= 0 and d.max() <= 120 and c.min() >= 0 and c.max() <= 1
    # A callable curve gives the same samples as the params it computes.
    fn = nm.generate_samples(7, 500, lambda x: 0.004 + TRUE.scale * x**TRUE.power, D_RANGE)
    np.testing.assert_array_equal(fn[0], d)
    np.testing.assert_allclose(fn[1], c, rtol=1e-12)
    with pytest.raises(ValueError, match="finite variance"):
        nm.generate_samples(0, 10, lambda x: -x, D_RANGE)
    with pytest.raises(ValueError, match="d_range"):
        nm.generate_samples(0, 10, TRUE, (10.0, 5.0))


# ---------------------------------------------------------------------------------------
# CSV I/O
# ---------------------------------------------------------------------------------------
def test_save_load_round_trip(tmp_path):
    d, c = nm.generate_samples(1, 300, CLIPPED, D_RANGE)
    assert np.any(c == 0)
    path = tmp_path / "s.csv"
    nm.save_samples(path, d, c)
    d2, c2 = nm.load_samples(path)
    np.testing.assert_array_equal(d2, d)
    np.testing.assert_array_equal(c2, c)
    assert path.read_text().splitlines()[0] == "distance,confidence"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.csv"]  # no temp file left
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # as open() would, not mkstemp's 0600


def test_save_is_atomic_on_error(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("distance,confidence\n1,0.5\n")
    with pytest.raises(ValueError, match="outside"):
        nm.save_samples(path, [1.0, 2.0], [0.5, 1.5])
    assert path.read_text() == "distance,confidence\n1,0.5\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.csv"]


def test_load_formats(tmp_path):
    p = tmp_path / "headerless.csv"
    p.write_text("1.5,0.9\n\n# a comment\n2,0\n")
    d, c = nm.load_samples(p)
    np.testing.assert_array_equal(d, [1.5, 2.0])
    np.testing.assert_array_equal(c, [0.9, 0.0])
    p = tmp_path / "extra.csv"
    p.write_text("\ufeffid, Confidence ,label,DISTANCE\n0,0.25,person,10\n1,1,dog,0\n")
    d, c = nm.load_samples(p)
    np.testing.assert_array_equal(d, [10.0, 0.0])
    np.testing.assert_array_equal(c, [0.25, 1.0])
    p = tmp_path / "mu2.csv"
    p.write_text("distance,confidence\n3,1.8\n")
    assert nm.load_samples(p, mu_s=2.0)[1][0] == 1.8


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("", r"empty file: no header and no samples"),
        ("\n  \n# only a comment\n", r"empty file: no header and no samples"),
        ("distance,confidence\n", r"empty file: a header but no samples"),
        (
            "distance,conf\n1,0.5\n",
            r"line 1: header lacks column\(s\) confidence \(found: distance, conf\)",
        ),
        ("range,score\n1,0.5\n", r"line 1: header lacks column\(s\) distance, confidence"),
        (
            "distance,confidence\n1,0.5\n2,abc\n",
            r"line 3: confidence: could not parse 'abc' as a number",
        ),
        (
            "distance,confidence\n\n1,0.5\nfar,0.5\n",
            r"line 4: distance: could not parse 'far' as a number",
        ),
        ("distance,confidence\n1,nan\n", r"line 2: confidence: 'nan' is not a finite number"),
        ("distance,confidence\n1,0.5\n-3,0.5\n", r"line 3: negative distance -3.0"),
        ("distance,confidence\n1,1.2\n", r"line 2: confidence 1.2 outside \[0, 1\]"),
        ("1,0.5\n2,-0.1\n", r"line 2: confidence -0.1 outside \[0, 1\]"),
        ("distance,confidence\n1,0.5,7\n", r"line 2: expected 2 fields, got 3"),
        ("1,0.5,7\n", r"line 1: a headerless file needs exactly 2 columns"),
        ("1,0.5\n2\n", r"line 2: expected 2 fields, got 1"),
    ],
)
def test_load_errors_name_file_line_and_problem(tmp_path, text, pattern):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=pattern) as exc:
        nm.load_samples(p)
    assert str(exc.value).startswith(f"{p}: ")


# ---------------------------------------------------------------------------------------
# Figure, demo data, command line
# ---------------------------------------------------------------------------------------
def test_plot_writes_png(tmp_path, fitted_clipped):
    d, c, params, _ = fitted_clipped
    path = tmp_path / "fit.png"
    nm.plot_fit(d, c, params, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 400
    assert img[..., :3].std() > 0.05  # not a blank canvas


def test_demo_file_matches_documented_command(tmp_path):
    """data/detector_samples.csv is exactly what the module docstring's command writes."""
    from pathlib import Path

    demo = Path(__file__).resolve().parents[1] / "data" / "detector_samples.csv"
    out = tmp_path / "regen.csv"
    nm.main(
        [
            "generate",
            str(out),
            "--n",
            "2000",
            "--seed",
            "5",
            "--floor",
            "0.004",
            "--var-at",
            "120",
            "0.35",
            "--power",
            "1.7",
            "--d-range",
            "0",
            "120",
        ]
    )
    d, c = nm.load_samples(demo)
    d2, c2 = nm.load_samples(out)
    np.testing.assert_allclose(d2, d, rtol=1e-12)
    np.testing.assert_allclose(c2, c, rtol=1e-12, atol=1e-15)
    assert len(d) == 2000 and d.max() <= 120 and np.any(c == 0)


def test_cli_fit_prints_bands(tmp_path, capsys):
    d, c = nm.generate_samples(2, 400, TRUE, D_RANGE)
    path = tmp_path / "s.csv"
    nm.save_samples(path, d, c)
    nm.main(["fit", str(path), "--cell-size", "30", "--steps", "300"])
    out = capsys.readouterr().out
    assert "row 3 (d = 90 m)" in out and "noise.band_scale=[1," in out
