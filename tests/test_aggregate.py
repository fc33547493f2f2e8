"""The aggregation step on fixture job outputs (hand-made summary.json + results.npz)."""

import json
import os

import numpy as np
import pytest

from nats_jax import aggregate as agg
from nats_jax import store


def base_config(**cell):
    cfg = {
        "k": 5,
        "J": 4,
        "T": 6,
        "trials": 3,
        "seed": 0,
        "mu_s": 1.0,
        "precision": "float32",
        "policy": {"name": "nats"},
        "grid": {"n1": 16, "n2": 16, "cell_size": 1.0, "start_cell": 0},
        "noise": {"model": "one_sided", "sigma2": 0.005, "band_scale": [1.0, 4.0, 9.0]},
        "sim": {"mode": "async", "jitter": 0.5, "latency": 0.0, "p_drop": 0.0},
        "sbl": {"a": 0.1, "b": 1.0, "gamma0": 1e8, "em_iters": 30, "binarize": True},
        "reward": {"alpha": 0.0},
        "sensing": {"kind": "pyramid", "sides": [1, 2, 4, 8]},
        "progress": False,
    }
    for key, v in cell.items():
        node = cfg
        *path, last = key.split(".")
        for p in path:
            node = node[p]
        node[last] = v
    return cfg


def write_job(path, full, code="0.1.0+gabc", extra=None, **cell):
    os.makedirs(path, exist_ok=True)
    full = np.asarray(full, bool)
    cfg = base_config(**cell)
    np.savez(
        os.path.join(path, "results.npz"),
        full_recovery=full,
        partial_recovery=full.astype(float) * 0.5 + 0.5,
        **(extra or {}),
    )
    store.save_summary(str(path), {"config": cfg, "provenance": {"code": code}})


FULL_A = [[0, 0, 1, 1, 1, 1], [0, 1, 1, 1, 1, 1], [0, 0, 0, 0, 1, 1]]  # 3 trials, T = 6
FULL_B = [[0, 0, 0, 0, 0, 1], [0, 0, 0, 0, 0, 0], [0, 0, 0, 1, 1, 1]]


def test_table_values_and_figure(tmp_path):
    write_job(tmp_path / "a", FULL_A, **{"policy.name": "nats"})
    write_job(tmp_path / "b", FULL_B, **{"policy.name": "rnd"})
    # A half-written job (no results.npz) is not a job.
    os.makedirs(tmp_path / "partial")
    (tmp_path / "partial" / "summary.json").write_text("{}")
    info = agg.aggregate([str(tmp_path)], str(tmp_path / "out"), kind="curves")
    assert info["jobs"] == 2
    rows = agg.read_csv(str(tmp_path / "out" / "table.csv"))
    assert len(rows) == 2 * 6
    nats = sorted((r for r in rows if r["policy"] == "nats"), key=lambda r: r["T"])
    a = np.array(FULL_A, float)
    np.testing.assert_allclose([r["mean"] for r in nats], a.mean(0))
    np.testing.assert_allclose([r["se"] for r in nats], a.std(0, ddof=1) / np.sqrt(3))
    assert all(r["n"] == 3 for r in nats)
    assert [r["time"] for r in nats] == [t / 4 for t in range(1, 7)]
    assert nats[0]["k"] == 5 and nats[0]["J"] == 4 and nats[0]["band_scale"] == "1-4-9"
    thr = agg.read_csv(str(tmp_path / "out" / "thresholds.csv"))
    r = next(r for r in thr if r["policy"] == "nats" and r["threshold"] == 0.5)
    assert r["T"] == 3  # mean at T = 3 is 2/3 > 0.5, at T = 2 it is 1/3
    r = next(r for r in thr if r["policy"] == "rnd" and r["threshold"] == 0.7)
    assert r["T"] is None and r["time"] is None  # never reached: blank, not a number
    for ext in ("png", "pdf"):
        assert (tmp_path / "out" / f"figure.{ext}").stat().st_size > 5000


@pytest.mark.parametrize("kind,x", [("agents", "J"), ("sparsity", "k")])
def test_threshold_figures(tmp_path, kind, x):
    for v in (1, 2, 4):
        write_job(tmp_path / f"n{v}", FULL_A, **{x: v})
        write_job(tmp_path / f"r{v}", FULL_B, **{x: v, "policy.name": "rnd"})
    info = agg.aggregate([str(tmp_path)], str(tmp_path), kind=kind, threshold=0.7)
    assert info["jobs"] == 6
    assert (tmp_path / "figure.png").stat().st_size > 5000


# Travel per agent (trials, T, J = 2) and targets found (trials, T) for the field kinds.
TRAVEL = np.cumsum(
    np.array(
        [
            [[0, 0], [10, 30], [0, 0], [20, 20], [0, 0], [60, 0]],
            [[0, 0], [0, 40], [40, 0], [0, 0], [0, 0], [0, 0]],
            [[100, 100], [0, 0], [0, 0], [0, 0], [0, 0], [0, 0]],
        ],
        float,
    ),
    1,
)
FOUND = np.array([[0, 1, 1, 2, 2, 3], [0, 0, 1, 1, 1, 2], [0, 0, 0, 1, 1, 1]])


def test_travel_and_budget_kinds(tmp_path):
    extra = {"travel": TRAVEL, "found": FOUND}
    for alpha in (0.1, 1.0):
        write_job(tmp_path / f"n{alpha}", FULL_A, extra=extra, **{"reward.alpha": alpha})
        write_job(
            tmp_path / f"p{alpha}",
            FULL_B,
            extra=extra,
            **{"reward.alpha": alpha, "policy.name": "point"},
        )
    agg.aggregate([str(tmp_path)], str(tmp_path / "t"), kind="travel")
    tr = agg.read_csv(str(tmp_path / "t" / "travel.csv"))
    r = next(r for r in tr if r["policy"] == "nats" and r["alpha"] == 0.1)
    # First full recovery at T = 3, 2, 5: mean travel per agent then 20, 20, 100 m.
    assert r["found"] == 3 and r["trials"] == 3
    np.testing.assert_allclose(r["travel_mean"], 140 / 3)
    np.testing.assert_allclose(r["travel_se"], np.std([20, 20, 100], ddof=1) / np.sqrt(3))
    r = next(r for r in tr if r["policy"] == "point" and r["alpha"] == 1.0)
    assert r["found"] == 2  # FULL_B's second trial never recovers
    agg.aggregate([str(tmp_path)], str(tmp_path / "b"), kind="budget")
    bud = agg.read_csv(str(tmp_path / "b" / "budget.csv"))
    got = {
        r["budget_m"]: r["found_mean"] for r in bud if r["policy"] == "nats" and r["alpha"] == 1.0
    }
    # Budgets 0, 50, 100 m (up to the longest travel): trial 0 (per-agent travel 0, 20,
    # 20, 40, 40, 70) finds 0, 2, 3; trial 1 (0, 20, 40, 40, 40, 40) 0, 2, 2; trial 2
    # (100 from the first measurement on) 0, 0, 1.
    assert sorted(got) == [0.0, 50.0, 100.0]
    np.testing.assert_allclose([got[b] for b in sorted(got)], [0, 4 / 3, 2])
    assert (tmp_path / "b" / "figure.png").stat().st_size > 5000  # one panel per alpha


def test_sensor_options_differ_only_within_one_sensor(tmp_path):
    """A pyramid job (no sensing.sides) beside a region job (sides, shapes) is one table
    (experiment=sensing_compare); two region jobs with other sides are not."""

    def job(name, full, sensing, **cell):
        write_job(tmp_path / name, full, **cell)
        with open(tmp_path / name / "summary.json") as f:
            summary = json.load(f)
        summary["config"]["sensing"] = sensing
        store.save_summary(str(tmp_path / name), summary)

    job("p", FULL_A, {"kind": "pyramid"})
    job("r", FULL_B, {"kind": "region", "sides": [1, 2, 4, 8], "shapes": "squares"})
    jobs = agg.load_jobs([str(tmp_path)])
    assert sorted(j["cell"]["sensing"] for j in jobs) == ["pyramid", "region"]
    assert not any(c.startswith("sensing.") for c in jobs[0]["cell"])  # no column of its own
    job("r2", FULL_B, {"kind": "region", "sides": [1, 2], "shapes": "squares"}, k=3)
    os.remove(tmp_path / "p" / "summary.json")
    with pytest.raises(agg.AggregateError, match="sensing.sides"):
        agg.load_jobs([str(tmp_path)])


def test_refuses_mixed_versions_and_settings(tmp_path):
    write_job(tmp_path / "a", FULL_A, code="0.1.0+g111")
    write_job(tmp_path / "b", FULL_B, code="0.1.0+g222", **{"k": 3})
    with pytest.raises(agg.AggregateError, match="code version"):
        agg.load_jobs([str(tmp_path)])
    assert len(agg.load_jobs([str(tmp_path)], allow_mixed=True)) == 2

    write_job(tmp_path / "c", FULL_A, code="0.1.0+g111", **{"k": 4, "trials": 200})
    os.remove(tmp_path / "b" / "summary.json")
    with pytest.raises(agg.AggregateError, match="trials"):
        agg.load_jobs([str(tmp_path)])


def test_refuses_duplicate_cells_and_reads_several_folders(tmp_path):
    write_job(tmp_path / "local" / "a", FULL_A)
    write_job(tmp_path / "slurm" / "b", FULL_B, **{"k": 1})
    assert len(agg.load_jobs([str(tmp_path / "local"), str(tmp_path / "slurm")])) == 2
    write_job(tmp_path / "slurm" / "c", FULL_B)  # same cell as local/a
    with pytest.raises(agg.AggregateError, match="twice"):
        agg.load_jobs([str(tmp_path)])


def test_cli_error_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        agg.main([str(tmp_path)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no job results" in err[0]


def test_sensing_is_a_cell_coordinate(tmp_path):
    """The same policy under pyramid and region sensing: two cells (a `sensing` column)
    and two figure lines, not a duplicate."""
    from nats_jax import plots

    write_job(tmp_path / "p", FULL_A)
    write_job(tmp_path / "r", FULL_B, **{"sensing.kind": "region"})
    agg.aggregate([str(tmp_path)], str(tmp_path / "out"), kind="curves")
    rows = agg.read_csv(str(tmp_path / "out" / "table.csv"))
    region = [r["mean"] for r in sorted(rows, key=lambda r: r["T"]) if r["sensing"] == "region"]
    np.testing.assert_allclose(region, np.array(FULL_B, float).mean(0))
    lines = {plots._line(r) for r in rows}
    assert len(lines) == 2
    assert {plots._style(x)[0] for x in lines} == {"NATS", "NATS, region sensing"}


def test_noise_kind_lines_per_policy_and_estimate(tmp_path):
    """Kind noise: cells over sigma2 x noise model, the llr estimate's cells a line of
    their own (an `estimate` column); never-reached thresholds are blank."""
    for model in ("one_sided", "gaussian"):
        for s2 in (0.005, 0.05):
            for est in ("policy", "llr"):
                cell = {"noise.model": model, "noise.sigma2": s2, "estimate": est}
                full = FULL_A if est == "llr" or s2 == 0.005 else np.zeros((3, 6))
                write_job(tmp_path / f"{model}{s2}{est}", full, **cell)
    info = agg.aggregate([str(tmp_path)], str(tmp_path), kind="noise", threshold=0.5)
    assert info["jobs"] == 8
    thr = agg.read_csv(str(tmp_path / "thresholds.csv"))
    pick = {
        (r["noise_model"], r["sigma2"], r["estimate"]): r["T"] for r in thr if r["threshold"] == 0.5
    }
    assert pick[("one_sided", 0.05, "llr")] == 3 and pick[("one_sided", 0.05, "policy")] is None
    for ext in ("png", "pdf"):
        assert (tmp_path / f"figure.{ext}").stat().st_size > 5000


def test_teams_are_cell_coordinates(tmp_path):
    """guts_field sweeps team=guts4,guts8 (and STAR's settings): the team's name, the
    target placement, risk weight, budget and detection threshold are cell coordinates,
    and a team's agents/scales/speeds go with its name (no 'jobs differ' refusal)."""
    for name, agents in (("guts4", ["ground"] * 3 + ["aerial"]), ("guts8", ["ground"] * 8)):
        team = {"kind": name, "agents": agents, "scales": [1.0] * len(agents)}
        write_job(tmp_path / name, FULL_A, team=team, world={"targets": "stealthy"})
    write_job(tmp_path / "risk", FULL_B, team={"kind": "guts4"}, **{"reward.risk": 1.0})
    info = agg.aggregate([str(tmp_path)], str(tmp_path / "out"), kind="curves")
    assert info["jobs"] == 3
    rows = agg.read_csv(str(tmp_path / "out" / "table.csv"))
    cells = {(r["team"], r["targets"], r["risk"]) for r in rows}
    assert cells == {("guts4", "stealthy", None), ("guts8", "stealthy", None), ("guts4", None, 1.0)}
    # A team's details are not coordinates of their own: one name, two teams, refused.
    x = {"kind": "guts8", "agents": ["aerial"]}
    write_job(tmp_path / "x", FULL_A, team=x, world={"targets": "stealthy"})
    with pytest.raises(agg.AggregateError, match="appears twice"):
        agg.aggregate([str(tmp_path)], str(tmp_path / "out2"), kind="curves")


@pytest.mark.parametrize(
    "key,values",
    [
        ("cast.simulations", (8, 16)),
        ("cast.depth", (1, 3)),
        ("world.max_steps", (3, 10)),
        ("metrics.ospa_cutoff", (1.0, 3.0)),
        ("sim.speed", (1.0, 2.0)),
    ],
)
def test_a_sweep_over_any_key_is_cells_of_their_own(tmp_path, key, values):
    """A multirun over cast.simulations (or cast.depth, world.max_steps,
    metrics.ospa_cutoff, any key that is not a column) ran, then the aggregate refused it
    ("cell ... appears twice", even with --allow-mixed). A cell's identity is its whole
    config: the jobs are two cells, refused without --allow-mixed by naming the key, and
    with it the key is a column of the tables."""
    group, name = key.split(".")
    for v, full in zip(values, (FULL_A, FULL_B)):
        write_job(tmp_path / f"{name}{v}", full, **{group: {name: v}})
    with pytest.raises(agg.AggregateError, match=f"not cell coordinates \\({key}: ") as e:
        agg.load_jobs([str(tmp_path)])
    assert "twice" not in str(e.value)
    info = agg.aggregate([str(tmp_path)], str(tmp_path / "out"), allow_mixed=True)
    assert info["jobs"] == 2
    rows = agg.read_csv(str(tmp_path / "out" / "table.csv"))
    for v, full in zip(values, (FULL_A, FULL_B)):
        got = sorted((r for r in rows if r[key] == v), key=lambda r: r["T"])
        np.testing.assert_allclose([r["mean"] for r in got], np.array(full, float).mean(0))
    # the same config twice is still one cell twice
    write_job(tmp_path / "again", FULL_A, **{group: {name: values[0]}})
    with pytest.raises(agg.AggregateError, match="appears twice"):
        agg.load_jobs([str(tmp_path)], allow_mixed=True)


def test_budget_figure_draws_a_policy_without_travel_term_in_every_panel(monkeypatch):
    """terrain_targets runs point once at alpha 0 (it reads no travel weight: a swept
    alpha is refused for it) beside NATS at alpha 0.1 and 1: one panel per NATS setting,
    point's line in each, no panel of its own."""
    from nats_jax import plots

    saved = []
    monkeypatch.setattr(plots, "_save", lambda fig, base: saved.append(fig))
    row = lambda pol, alpha, b, f: dict(  # noqa: E731
        policy=pol, alpha=alpha, radius=None, budget_m=b, found_mean=f, found_se=0.1
    )
    rows = [row("nats", a, b, b / 100 + a) for a in (0.1, 1.0) for b in (0.0, 50.0, 100.0)]
    rows += [row("point", 0.0, b, b / 200) for b in (0.0, 50.0, 100.0)]
    plots.budget_figure(rows, "unused")
    axes = saved[0].axes
    assert [ax.get_title() for ax in axes] == ["alpha = 0.1", "alpha = 1"]
    for ax in axes:
        assert len(ax.lines) == 2  # nats at the panel's alpha and point
        np.testing.assert_allclose(ax.lines[1].get_ydata(), [0.0, 0.25, 0.5])
