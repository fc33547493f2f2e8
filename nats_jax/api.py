"""The public functional API (`nats_jax.make`, `nats_jax.make_env`,
`nats_jax.make_params`): the same validation as `config.build` (`config.validate`), so
a cell the CLI refuses is refused here too, with the same one-line ConfigError; then
the pure trial functions of `nats_jax.simulate.make` (the runner and the program cache
call that one directly, on specs that were validated already)."""

from __future__ import annotations

from nats_jax import config, runner, simulate
from nats_jax.types import Params, Spec


def make(spec: Spec, params: Params | None = None, **kwargs) -> simulate.Env:
    """`simulate.make(spec, params, **kwargs)` after `config.validate(spec, params)`
    (spec alone: the parameters' defaults)."""
    config.validate(spec, params if params is not None else config.make_params())
    return simulate.make(spec, params, **kwargs)


def make_env(spec: Spec, params: Params | None = None, **kwargs):
    """`nats_jax.env.make_env(spec, params, **kwargs)` (model §14: the simulator as an
    environment, gymnax's signatures) after `config.validate(spec, params)`."""
    from nats_jax import env

    params = params if params is not None else config.make_params()
    config.validate(spec, params)
    return env.make_env(spec, params, **kwargs)


def make_params(**kwargs) -> Params:
    """`config.make_params(**kwargs)` after each number's own rule (`config.check_keys`;
    rules that need the spec, such as k <= M, are `make`'s)."""
    params = config.make_params(**kwargs)
    config.check_keys(config.values_of(Spec(), params))
    return params


def run_cells(spec: Spec, params: list[Params], seeds: list[int], trials: int, progress=None,
              memory_mb: float | None = None) -> list[runner.CellResult]:  # fmt: skip
    """`runner.run_cells(...)` after its arguments' checks (`config.check_cells`: the
    spec's field types, one seed per cell, each params' rules, k within the grid,
    trials >= 1), one ConfigError naming the field."""
    config.check_cells(spec, params, seeds, trials)
    return runner.run_cells(spec, params, seeds, trials, progress, memory_mb)


def run_cell(spec: Spec, params: Params, seed: int, trials: int, progress=None,
             memory_mb: float | None = None) -> runner.CellResult:  # fmt: skip
    """`runner.run_cell(...)` after `config.check_cells`."""
    return run_cells(spec, [params], [seed], trials, progress, memory_mb)[0]
