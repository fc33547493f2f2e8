"""One home for the defaults: the YAML composes to the schema's defaults,
make_params and Spec take theirs from it, and build returns everything a run needs."""

import dataclasses

from omegaconf import OmegaConf

from nats_jax import config, schema
from nats_jax.types import Spec


def test_yaml_defaults_are_the_schema(compose):
    cfg = OmegaConf.to_container(compose(), resolve=True)
    assert cfg == schema.as_dict()


def test_make_params_and_spec_defaults_are_the_schema(compose):
    run = config.build(compose())
    for name, x, y in zip(run.params._fields, run.params, config.make_params(n_agents=4)):
        assert (x == y).all(), name
    assert run.spec == Spec()
    assert (run.trials, run.seed, run.k, run.J, run.memory_mb, run.precision) == (
        40,
        0,
        5,
        4,
        4096.0,
        "float32",
    )
    assert run.report_T == [32, 48, 64, 96, 128] and run.thresholds == [0.5, 0.7]


def test_missing_keys_take_the_schema_defaults():
    """A plain mapping with a few keys builds (the rest from the schema)."""
    run = config.build({"k": 2, "grid": {"n1": 8, "n2": 8}})
    assert run.spec == dataclasses.replace(Spec(), n1=8, n2=8) and int(run.params.k) == 2
    assert schema.number_type("grid.n1") is int and schema.number_type("sim.jitter") is float


def test_yaml_files_are_written_from_the_schema():
    """conf/config.yaml and conf/noise/bands.yaml are `python -m nats_jax.schema --write`'s
    output, byte for byte (edit the schema, then rewrite them)."""
    root = schema._conf_dir()
    for path, text in schema.yaml_files().items():
        assert (root / path).read_text() == text, (
            f"conf/{path}: run python -m nats_jax.schema --write"
        )
