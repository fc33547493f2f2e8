"""Shared fixtures."""

import json
import os

import hydra

import nats_jax

nats_jax.use_host_devices()  # as the CLI does, before JAX starts (tests then shard alike)

import jax  # noqa: E402
import pytest  # noqa: E402
from hydra import initialize_config_module  # noqa: E402

from nats_jax import programs  # noqa: E402

# One persistent compilation cache for the whole run, from its first test (as every
# run of the CLI has): a program that took over a second to compile is loaded, not
# compiled again, by any later test of either worker that builds the same program
# (JAX keys it by the program's text, so a fresh closure of the same cell hits).
programs.use_compile_cache()


@pytest.fixture
def x64():
    """Run a test in float64 and restore the previous setting afterwards."""
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", old)


@pytest.fixture(scope="session")
def compose():
    """compose(*overrides): conf/config.yaml composed in process by Hydra, as `nats-sim`
    composes it (without the `hydra` node)."""

    def compose_(*overrides):
        with initialize_config_module("nats_jax.conf", version_base="1.3"):
            return hydra.compose("config", overrides=list(overrides))

    return compose_


@pytest.fixture(scope="session")
def sim(compose):
    """sim(*args, out=FOLDER): `nats-sim ARGS hydra.run.dir=FOLDER` in this process
    (`policy=NAME` rewritten as the CLI does, then `app.run`); returns the summary and
    raises SystemExit where the CLI would exit. Tests of the real CLI's exit codes,
    stderr and folders run it as a subprocess."""
    from nats_jax import app

    def sim_(*args, out):
        return app.run(compose(*app._policy_overrides(list(args))), str(out))

    return sim_


SUBPROCESS_MODULES = {"test_cli", "test_launchers", "test_sharding", "test_notebook"}


def pytest_collection_modifyitems(items):
    """Marks `subprocess` every test that starts another process: the modules that are
    about processes (CLI, launchers, sharding, the notebook's kernel) and any test whose
    code calls nats_sim(...) or subprocess. The fast suite is
    `pytest -m "not slow and not subprocess"`."""
    import inspect

    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        try:
            source = inspect.getsource(item.function)
        except (OSError, TypeError):
            source = ""
        if module in SUBPROCESS_MODULES or "nats_sim(" in source or "subprocess." in source:
            item.add_marker(pytest.mark.subprocess)


_COMPILE = {"backend": 0.0, "trace": 0.0, "lower": 0.0, "n": 0, "hits": 0}
_EVENTS = {
    "/jax/core/compile/backend_compile_duration": "backend",
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
}


def _on_duration(event, secs, **_):
    part = _EVENTS.get(event)
    if part:
        _COMPILE[part] += secs
        _COMPILE["n"] += part == "backend"


def _on_event(event, **_):
    _COMPILE["hits"] += event == "/jax/compilation_cache/cache_hits"


jax.monitoring.register_event_duration_secs_listener(_on_duration)
jax.monitoring.register_event_listener(_on_event)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    """Each test's time in JAX's trace, lowering and XLA compile (jax.monitoring's
    duration events; a persistent-cache hit counts no compile), kept on the test's
    call report for the summary below (it crosses xdist's worker boundary this way;
    fixtures' programs count to none)."""
    before = dict(_COMPILE)
    yield
    spent = {k: _COMPILE[k] - before[k] for k in _COMPILE}
    item.user_properties.append(("jax_compile", spent))


def pytest_terminal_summary(terminalreporter):
    """The tests that spent longest building programs (trace + lower + XLA compile), and
    the run's total: where a faster suite is to be found (docs/development.md)."""
    rows = {}
    for rep in terminalreporter.stats.get("passed", []) + terminalreporter.stats.get("failed", []):
        for name, spent in getattr(rep, "user_properties", ()):
            if name == "jax_compile" and rep.when == "call":
                rows[rep.nodeid] = spent
    if not rows:
        return
    total = {k: sum(r[k] for r in rows.values()) for k in _COMPILE}
    build = lambda r: r["backend"] + r["trace"] + r["lower"]  # noqa: E731
    tr = terminalreporter
    tr.write_sep("=", "slowest 15 program builds (trace + lower + XLA compile)")
    for nodeid, r in sorted(rows.items(), key=lambda kv: -build(kv[1]))[:15]:
        tr.write_line(
            f"{build(r):7.2f}s  ({r['n']:3d} compiles, {r['backend']:6.2f}s XLA)  {nodeid}"
        )
    tr.write_line(
        f"all tests: {build(total):.0f}s building programs ({total['n']} XLA compiles, "
        f"{total['backend']:.0f}s of it in XLA, {total['trace']:.0f}s tracing, "
        f"{total['lower']:.0f}s lowering; {total['hits']} programs loaded from the "
        f"persistent cache)"
    )
    log = os.environ.get("NATS_JAX_BUILD_LOG")  # every test's row, as JSON
    if log:
        with open(log, "w") as f:
            json.dump(rows, f, indent=0)
