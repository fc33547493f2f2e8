"""Shared fixtures."""

import hydra

import nats_jax

nats_jax.use_host_devices()  # as the CLI does, before JAX starts (tests then shard alike)

import jax  # noqa: E402
import pytest  # noqa: E402
from hydra import initialize_config_module  # noqa: E402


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
