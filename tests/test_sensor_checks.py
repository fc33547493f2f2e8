"""A user's sensor checked before any work (`sensing.check_sensor`): its table, its
belief variances, its `validate` and one `measure`; readings that turn non-finite in
the program are named as the sensor's (checks.READING), not blamed on the policy. Each
case is the disc sensor of examples/ with one thing broken."""

import os
import textwrap

import pytest

from nats_jax import app, config

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")
SMALL = {"grid": {"n1": 5, "n2": 5}, "T": 6, "J": 2, "k": 1, "trials": 2, "progress": False}

# (name, the body after `s = disc_sensor.make(spec, grid, visibility)`, what the line says)
BROKEN = [
    (
        "cells_past_M",
        "t = s.table; c = t.cells.copy(); c[12, 0] = 99\ns = s._replace(table=t._replace(cells=c))",
        "table.cells[12, 0] = 99 on a valid slot",
    ),
    (
        "cells_negative",
        "t = s.table; c = t.cells.copy(); c[12, 1] = -1\ns = s._replace(table=t._replace(cells=c))",
        "table.cells[12, 1] = -1 on a valid slot",
    ),
    (
        "band_past",
        "t = s.table; b = t.band.copy(); b[12, 0] = 7\ns = s._replace(table=t._replace(band=b))",
        "table.band[12, 0] = 7 on a valid slot",
    ),
    (
        "pos_past",
        "t = s.table; p = t.pos.copy(); p[2] = 40\ns = s._replace(table=t._replace(pos=p))",
        "table.pos[2] = 40, not a cell",
    ),
    (
        "cells_float",
        "t = s.table\ns = s._replace(table=t._replace(cells=t.cells.astype(float)))",
        "table.cells is float64",
    ),
    (
        "measure_scalar",
        "s = s._replace(measure=lambda k, b, a, p: jnp.float32(0))",
        "returned ShapeDtypeStruct, not a tuple",
    ),
    (
        "measure_outside",
        "m = s.measure\n"
        "s = s._replace(measure=lambda k, b, a, p: (m(k, b, a, p)[0] + 30,) + m(k, b, a, p)[1:])",
        "slot of action 0 is 30 on valid slot",
    ),
    (
        "measure_raises",
        "def m(*a):\n    raise RuntimeError('boom')\ns = s._replace(measure=m)",
        "measure(key, beta, action, params) raised RuntimeError: boom",
    ),
    (
        "measure_dtype",
        "m = s.measure\n"
        "s = s._replace(measure=lambda k, b, a, p: m(k, b, a, p)[:3] + (m(k, b, a, p)[3] > 0,))",
        "not a tuple (slot, band, valid, y)",
    ),
    (
        "measure_nan",
        "m = s.measure\n"
        "s = s._replace(measure=lambda k, b, a, p: m(k, b, a, p)[:3] + (m(k, b, a, p)[3] / 0,))",
        "not a finite reading",
    ),
    (
        "var_negative",
        "s = s._replace(belief_var=lambda p: -jnp.ones(3))",
        "not finite variances > 0",
    ),
    (
        "var_int",
        "s = s._replace(belief_var=lambda p: jnp.ones(3, jnp.int32))",
        "belief_var(params) returned int32 (3,), not a float vector",
    ),
]


def write_sensor(folder, name, body, validate=None):
    (folder / f"{name}.py").write_text(
        "import jax.numpy as jnp\nimport disc_sensor\n\n\n"
        "def make(spec, grid, visibility=None):\n"
        "    s = disc_sensor.make(spec, grid, visibility)\n"
        + textwrap.indent(body, "    ")
        + "\n    return s\n"
        + (f"\n\ndef validate(spec, params, options):\n{textwrap.indent(validate, '    ')}\n"
           if validate else "")
    )  # fmt: skip


@pytest.fixture
def sensors(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_broken_sensors_refused_in_one_line_before_any_work(sensors):
    """Each of these exited 0 with results written (cells wrapped or dropped by JAX's
    indexing, recovery 0), or gave a 21-69-line traceback; now one ConfigError naming
    sensing.kind, the module and the problem, from `config.build` (what `nats-sim`
    runs first)."""
    for name, body, says in BROKEN:
        write_sensor(sensors, name, body)
        with pytest.raises(config.ConfigError) as e:
            config.build({**SMALL, "sensing": {"kind": name}})
        msg = str(e.value)
        assert e.value.key == "sensing.kind" and "\n" not in msg, msg
        assert f"sensor module {name!r}" in msg and says in msg, (name, msg)


def test_validate_that_raises_or_returns_the_wrong_kind(sensors):
    for name, body, says in [
        (
            "val_raises",
            "raise KeyError('radius')",
            "validate(spec, params, options) raised KeyError",
        ),
        ("val_kind", "return 'bad'", "returned 'bad', not None or (key, value, allowed)"),
    ]:
        write_sensor(sensors, name, "pass", validate=body)
        with pytest.raises(config.ConfigError) as e:
            config.build({**SMALL, "sensing": {"kind": name}})
        assert e.value.key == "sensing.kind" and says in str(e.value), str(e.value)


def test_a_good_sensor_passes(sensors):
    run = config.build({**SMALL, "sensing": {"kind": "disc_sensor"}})
    assert run.spec.sensing == "disc_sensor"


def test_nan_readings_later_name_the_sensor(sensors, sim, capsys, tmp_path):
    """A measure that returns NaN only after the first reading passes the build-time
    call; the program flags it (checks.READING) and the run is refused naming the
    sensor, not "policy 'nats' returned action 127 ... outside the action table"."""
    body = (
        "m = s.measure\n"
        "def late(k, b, a, p):\n"
        "    c, band, ok, y = m(k, b, a, p)\n"
        "    return c, band, ok, jnp.where(b[0] > 0, y, jnp.nan)\n"
        "s = s._replace(measure=late)"
    )
    write_sensor(sensors, "late_nan", body)
    # the build-time calls' world has its one target at cell 0: every reading finite
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        sim("sensing=late_nan", "grid.n1=5", "grid.n2=5", "T=6", "J=2", "k=1", "trials=2",
            "progress=false", out=out)  # fmt: skip
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "sensor 'late_nan' returned a reading that is not finite" in err
    assert "policy" not in err.split(":", 2)[-1].split(";")[0], err
    assert not any(f in os.listdir(out) for f in app_result_files()) if out.exists() else True


def app_result_files():
    return ("results.npz", "summary.json", "recovery.png")


_ = app
