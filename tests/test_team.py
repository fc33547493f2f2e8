"""Teams, GUTS's sensors, the detector threshold, stealthy targets, STAR's risk, the
exposure metric and the mission budget (model §13), against hand computations,
closed forms, Monte Carlo and today's arrays."""

import itertools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hydra import compose, initialize_config_module

from nats_jax import config, reward, simulate
from nats_jax.config import make_params
from nats_jax.runner import run_cell
from nats_jax.sensing import team
from nats_jax.types import Spec, TeamSpec, TerrainSpec
from nats_jax.world import make_grid, sample_weighted, stealthy_weights

HERE = os.path.dirname(os.path.abspath(__file__))
SIGMA2 = 0.005


def _compose(overrides):
    with initialize_config_module("nats_jax.conf", version_base=None):
        return compose("config", overrides=overrides)


# ---------------------------------------------------------------- team=same: today


# The cells of tests/data/team_same_base.npz, written by the simulator before teams existed:
# run_cell(Spec(**spec), make_params(**params), seed 0, 3 trials).
BASE_CELLS = {
    "nats": (dict(n1=8, n2=8, J=2, T=24, policy="nats"), dict(k=2)),
    "rsi_sync": (dict(n1=8, n2=8, J=3, T=24, policy="rsi", mode="sync"), dict(k=2)),
    "nats_terrain_travel": (
        dict(n1=6, n2=6, J=2, T=20, policy="nats", cell_size=30.0,
             terrain=TerrainSpec("generated", 6, 6, 30.0, 5.0)),
        dict(k=1, alpha=1.0, speed=1.0, sense_time=10.0, p_drop=0.3),
    ),
}  # fmt: skip


def test_team_same_is_the_default_and_builds_no_team():
    run_ = config.build(_compose(["team=same", "T=16", "grid.n1=8", "grid.n2=8"]))
    assert run_.spec.team is None and run_.J == 4
    run_ = config.build(_compose(["team=ground_aerial", "grid.n1=8", "grid.n2=8"]))
    assert run_.spec.team.kinds == ("ground", "ground", "aerial") and run_.J == run_.spec.J == 3


@pytest.mark.parametrize("name", sorted(BASE_CELLS))
def test_team_same_gives_todays_arrays_bit_for_bit(name):
    base = np.load(os.path.join(HERE, "data", "team_same_base.npz"))
    spec, params = BASE_CELLS[name]
    rec = run_cell(Spec(**spec), make_params(**params), 0, 3).records
    for f in ("full", "partial", "found", "agent", "action", "time", "travel"):
        np.testing.assert_array_equal(np.asarray(getattr(rec, f)), base[f"{name}.{f}"], f)


# ---------------------------------------------------------------- ground sensor


def test_ground_sensor_cells_and_variances_by_hand():
    """7 x 7 grid, standing at the centre (l, h) = (3, 3): every cell is within
    Chebyshev 3. Visibility: column l = 0 at 0.3 (under 0.5: not read), row h = 6 at
    0.8 (variance / 0.64), all else 1."""
    grid = make_grid(7, 7)
    M = grid.M
    frac = np.ones((M, M))
    h, l = np.divmod(np.arange(M), 7)
    frac[:, h == 6] = 0.8
    frac[:, l == 0] = 0.3
    cells, mult, valid = team.ground_slots(grid, frac, 0.5, 3)
    p = 3 * 7 + 3
    seen = {int(c): float(m) for c, m, v in zip(cells[p], mult[p], valid[p]) if v}
    assert len(seen) == 49 - 7 and not any(c % 7 == 0 for c in seen)
    assert seen[p] == pytest.approx(0.2)  # d = 0
    assert seen[3 * 7 + 4] == pytest.approx(1.0)  # (4, 3): d = 1
    assert seen[1 * 7 + 5] == pytest.approx(4.0)  # (5, 1): d = 2
    assert seen[6 * 7 + 5] == pytest.approx(9.0 / 0.64)  # (5, 6): d = 3, v = 0.8
    assert seen[6 * 7 + 1] == pytest.approx(9.0 / 0.64)  # (1, 6): d = 3 (|dh| = 3)
    # the corner (0, 0) sees only its own 4 x 4 quadrant (Chebyshev 3 inside the grid),
    # less column 0 (except itself: frac[p, p] is set to 0.3 too, so not even itself)
    assert valid[0].sum() == 16 - 4


def _measurer(spec, agent, action):
    """f(params, key) -> (cells, w, wy) of the loop's completion (`Simulator._measure`)
    of `agent`'s task `action` in a fresh trial, jitted once per spec."""
    sim = simulate.Simulator(spec)

    @jax.jit
    def go(params, key):
        s = sim.init(jax.random.PRNGKey(5), params)
        s = s._replace(action=s.action.at[agent].set(action))
        return sim._measure(key, s, agent, 1.0, params)[1:4]

    return lambda params, key=0: tuple(np.asarray(x) for x in go(params, jax.random.PRNGKey(key)))


def test_team_readings_carry_their_agents_variance():
    """Open ground, two ground agents with noise scales 1 and 2 standing at (3, 3) of a
    7 x 7 grid: the loop weighs agent j's reading of a cell at Chebyshev distance d by
    1 / (c_j sigma2 [1/5, 1, 4, 9][d])."""
    ts = TeamSpec(("ground", "ground"), (1.0, 2.0), (1.0, 1.0))
    spec, params = Spec(n1=7, n2=7, J=2, T=8, team=ts), make_params(k=2)
    for j, c in enumerate((1.0, 2.0)):
        cells, w, _ = _measurer(spec, j, 3 * 7 + 3)(params)
        seen = cells[w > 0]
        assert sorted(seen.tolist()) == list(range(49))
        h, l = np.divmod(seen, 7)
        d = np.maximum(np.abs(h - 3), np.abs(l - 3))
        want = 1.0 / (c * SIGMA2 * np.asarray(team.GROUND_SCALE)[d])
        np.testing.assert_allclose(w[w > 0], want, rtol=1e-6)


# ---------------------------------------------------------------- aerial sensor


def test_bresenham_line_by_hand():
    assert team.bresenham(4, 2) == [(0, 0), (1, 0), (2, 1), (3, 1), (4, 2)]
    assert team.bresenham(0, -3) == [(0, 0), (0, -1), (0, -2), (0, -3)]
    assert team.bresenham(-2, -2) == [(0, 0), (-1, -1), (-2, -2)]
    for dl, dh in itertools.product(range(-5, 6), repeat=2):
        line = team.bresenham(dl, dh)
        assert len(line) == max(abs(dl), abs(dh)) + 1 and line[-1] == (dl, dh)
        steps = np.abs(np.diff(np.array(line), axis=0))
        assert (steps.max(axis=1) == 1).all()  # 8-connected, one cell a step


def test_aerial_reading_is_its_flight_line_at_8_sigma2():
    """5 x 5 grid, flying from (0, 0) to (4, 2): cells 0, 1, 7, 8, 14 at 8 sigma2; with
    team.aerial_range = 2 the same flight is not an action, (2, 1) is."""
    params = make_params(k=1)
    for rng, ok in ((None, True), (2, False)):
        spec = Spec(n1=5, n2=5, J=1, T=4, team=TeamSpec(("aerial",), (1.0,), (1.0,), rng))
        sensor = team.make(spec, make_grid(5, 5))
        c, var, v = (x[2 * 5 + 4] for x in sensor.candidates(0, 0, params, None))
        if ok:
            assert sorted(np.asarray(c)[np.asarray(v)].tolist()) == [0, 1, 7, 8, 14]
            np.testing.assert_allclose(np.asarray(var)[np.asarray(v)], 8 * SIGMA2, rtol=1e-6)
        else:
            assert not np.asarray(v).any()
            c, var, v = (x[1 * 5 + 2] for x in sensor.candidates(0, 0, params, None))  # (2, 1)
            assert sorted(np.asarray(c)[np.asarray(v)].tolist()) == [0, 1, 7]


# ---------------------------------------------------------------- threshold


def test_detect_threshold_reports_readings_at_or_below_it_as_zero():
    """The same reading (key, action) with and without the threshold, through the
    loop: thresholded readings = where(y <= tau, 0, y) of the raw ones, for the pyramid
    and for a ground team."""
    tau = 0.05
    ts = TeamSpec(("ground",), (1.0,), (1.0,))
    for spec, a in (
        (Spec(n1=6, n2=6, J=1, T=4), 14 * 4 + 1),
        (Spec(n1=6, n2=6, J=1, T=4, team=ts), 14),
    ):
        hits, measure = 0, _measurer(spec, 0, a)
        for key in range(4):
            raw, thr = (measure(make_params(k=2, detect_threshold=x), key) for x in (None, tau))
            ok = raw[1] > 0
            y_raw, y_thr = raw[2][ok] / raw[1][ok], thr[2][ok] / thr[1][ok]
            np.testing.assert_allclose(y_thr, np.where(y_raw <= tau, 0.0, y_raw), rtol=1e-6)
            hits += int((y_raw <= tau).sum())
        assert hits > 0  # the threshold did something


# ---------------------------------------------------------------- stealthy targets


def test_stealthy_weights_by_hand():
    """5 cells: mean visibility 0.5, 0.1, 0.005, 0.9, 0.3; ceil(0.4 * 5) = 2 most
    concealed (cells 2, 1) weigh 1 / max(m, 0.01) = 100 and 10."""
    m = np.array([0.5, 0.1, 0.005, 0.9, 0.3])
    frac = np.tile(m, (5, 1))  # frac[p, c] = m_c for every p
    np.testing.assert_allclose(stealthy_weights(frac), [0, 10, 100, 0, 0])


def test_stealthy_placement_distribution_monte_carlo():
    """k = 1: P(c) = w_c / sum w; k = 2: inclusion probabilities of successive
    sampling, P(c in S) = sum over the first draw i of w_i/W (c = i, or w_c/(W - w_i)).
    20,000 draws; within 4.5 standard errors."""
    w = np.array([0.0, 1.0, 2.0, 0.0, 3.0, 4.0])
    n = 20_000
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    W = w.sum()
    for k in (1, 2):
        draws = np.asarray(
            jax.jit(jax.vmap(lambda key, k=k: sample_weighted(key, w, k, 1.0)))(keys)
        )
        assert (draws.sum(axis=1) == k).all() and (draws[:, w == 0] == 0).all()
        if k == 1:
            p = w / W
        else:
            p = np.array([
                sum(w[i] / W * (1.0 if i == c else w[c] / (W - w[i])) for i in range(6) if w[i])
                for c in range(6)
            ])  # fmt: skip
        se = np.sqrt(p * (1 - p) / n) + 1e-12
        assert np.all(np.abs(draws.mean(axis=0) - p) <= 4.5 * se), (k, draws.mean(0), p)


# ---------------------------------------------------------------- STAR's risk


def test_an_exposed_position_scores_lower():
    """Equal expected errors and distances: STAR's term picks the least exposed action;
    with w_v = 0 the first (ties to the lowest index)."""
    L, dist = jnp.ones(4), jnp.full(4, 2.0)
    risk = jnp.array([3.0, 0.5, 2.0, 1.0])
    valid = jnp.array([True, True, True, True])
    assert int(reward.choose_risk(L, dist, risk, valid, 0.0, jnp.inf, 1.0)) == 1
    assert int(reward.choose_risk(L, dist, risk, valid, 0.0, jnp.inf, 0.0)) == 0
    # a little more error against much less exposure: the risk term decides at w_v = 1
    L = jnp.array([1.0, 1.05, 1.0, 1.0])
    assert int(reward.choose_risk(L, dist, risk, valid, 0.0, jnp.inf, 1.0)) == 1
    valid = jnp.array([True, False, True, True])  # the least exposed is not valid
    assert int(reward.choose_risk(L, dist, risk, valid, 0.0, jnp.inf, 1.0)) == 3


def test_star_risk_by_hand_threat_levels_and_visibility():
    """model §13's risk(p) = q_p + sum_c v(c, p) q_c of every action's position, q the
    threat levels of the SBL posterior (read cells: E|beta| clipped; unread: the prior),
    against NumPy on a 6 x 6 terrain; open ground sums q with v = 1."""
    from math import erf

    from nats_jax.policies import nats
    from nats_jax.sensing import CellStats, load
    from nats_jax.terrain import for_spec, fraction_for_spec

    tspec = TerrainSpec("generated", 6, 6, 30.0, 5.0)
    rng = np.random.default_rng(5)
    prec = np.where(rng.random(36) < 0.5, 0.0, rng.uniform(20.0, 200.0, 36)).astype(np.float32)
    hy = (prec * rng.uniform(-0.1, 1.0, 36)).astype(np.float32)
    hy[np.flatnonzero(prec > 0)[:2]] = 0.0  # read cells whose posterior mean is 0
    params = make_params(threat_prior=0.07)
    for terrain in (tspec, None):
        spec = Spec(n1=6, n2=6, J=2, T=8, policy="star", cell_size=30.0, terrain=terrain)
        vis = None if terrain is None else for_spec(terrain)[1]
        sensor = load(spec, make_grid(6, 6, 30.0), vis)
        post = sensor.model.posterior(jnp.asarray(prec), jnp.asarray(hy), params)
        got = np.asarray(nats.risk_of(spec, sensor)(post, CellStats(prec, hy), params))
        mu, var = (np.asarray(x, np.float64) for x in post[:2])
        sd = np.sqrt(var)
        phi = np.array([0.5 * (1 + erf(-m / s / np.sqrt(2))) for m, s in zip(mu, sd)])
        fn = sd * np.sqrt(2 / np.pi) * np.exp(-(mu**2) / (2 * var)) + mu * (1 - 2 * phi)
        q = np.where(prec > 0, np.clip(fn, 0, np.where(mu == 0, 0.07, 1.0)), 0.07)
        assert (mu[hy == 0] == 0).all() and ((hy == 0) & (prec > 0)).sum() == 2
        v = fraction_for_spec(terrain).astype(np.float64) if terrain else np.ones((36, 36))
        want = (q + v.T @ q)[np.asarray(sensor.table.pos)]  # v[c, p]: p in sight from c
        np.testing.assert_allclose(got, want, rtol=2e-5)
        assert np.ptp(want) > 0


# ---------------------------------------------------------------- the experiments


TINY = ["grid.n1=6", "grid.n2=6", "T=24", "trials=2", "report_T=[24]", "progress=false"]


def test_field_experiments_normalize_by_range_and_the_default_by_mean():
    for exp in ("guts_field", "star_field"):
        run_ = config.build(_compose([f"experiment={exp}", *TINY]))
        assert run_.spec.normalize == "ptp" and float(run_.params.threat_prior) == np.float32(0.05)
    run_ = config.build(
        _compose(["T=16", "grid.n1=8", "grid.n2=8", "policy=star", "reward.threat_prior=0.2"])
    )
    assert run_.spec.normalize == "mean" and float(run_.params.threat_prior) == np.float32(0.2)
    with pytest.raises(config.ConfigError, match="reward.normalize"):
        config.build(_compose(["reward.normalize=range", "grid.n1=8", "grid.n2=8"]))


def test_guts_field_runs_end_to_end_at_tiny_size(tmp_path):
    from nats_jax import app

    cfg = _compose(["experiment=guts_field", "policy=rsi", "team=guts8", "sim.p_drop=1.0", *TINY])
    summary = app.run(cfg, str(tmp_path))
    assert summary["cell"]["J"] == 8 and summary["exposure"]["mean"] > 0
    with open(tmp_path / "summary.json") as f:
        assert json.load(f)["exposure"] == summary["exposure"]


def test_star_field_end_to_end_exposure_budget_and_stealthy_targets(tmp_path):
    """A star_field cell at tiny size: the targets (drawn again from the trial keys) lie
    on stealthy candidates, each record's exposure is sum_c [beta_c > 0] v(c, pos) by
    NumPy, no task completes after the budget and the metrics repeat after it."""
    from nats_jax import app
    from nats_jax.terrain import fraction_for_spec

    cfg = _compose(["experiment=star_field", "policy=star", "k=2", "sim.budget=12", *TINY])
    run_ = config.build(cfg)
    spec = run_.spec
    assert spec.targets == "stealthy" and spec.policy == "star" and spec.team is not None
    summary = app.run(cfg, str(tmp_path))
    assert summary["cell"]["policy"] == "star" and summary["exposure"]["mean"] > 0
    r = np.load(tmp_path / "results.npz")
    frac = fraction_for_spec(spec.terrain)
    w = stealthy_weights(frac)
    for i, key in enumerate(simulate.trial_keys(0, 2)):
        k_sig = simulate.stream(key, simulate.Stream.SIGNAL)
        beta = np.asarray(sample_weighted(k_sig, w, 2, 1.0)) > 0
        assert beta.sum() == 2 and (w[beta] > 0).all()
        agent, action = r["agent"][i], r["action"][i]
        done = agent >= 0
        want = np.where(done, [frac[beta, max(a, 0)].sum() for a in action], 0.0)
        np.testing.assert_allclose(r["exposure"][i], want, rtol=1e-5)
        assert 0 < done.sum() < spec.T and (r["time"][i][done] <= 12.0).all()
        last = done.sum() - 1
        assert (r["full_recovery"][i][last:] == r["full_recovery"][i][last]).all()
