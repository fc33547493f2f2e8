"""One mapping from the schema: each key names where its value goes (the Spec or
Params field and the conversion), and build, values_of, make_params and the aggregated
tables' cell keys are all read from it."""

import dataclasses

import numpy as np
import pytest
from hydra import compose, initialize_config_module

from nats_jax import aggregate, config, schema
from nats_jax.types import Params, Spec

# Spec fields that several keys (or none) make: config.build's own.
BUILT = {"J", "terrain", "sensing", "sensor_options", "team", "J_min"}
OVERRIDES = [
    "sim.speed=2.0",
    "reward.radius=30",
    "sim.fail_times=[1.0,null]",
    "noise.detect_threshold=0.1",
    "sim.budget=50",
    "noise.model=gaussian",
    "estimate=llr",
    "k=3",
    "noise.band_scale=[1,2,3]",
    "sbl.binarize=false",
    "reward.threat_prior=0.2",
    "reward.normalize=ptp",
    "policy=star",  # reads the threat prior (a key nothing reads is refused)
]


def test_every_params_field_has_one_key():
    fields = [p.field for _, p in schema.param_keys()]
    assert len(fields) == len(set(fields))
    assert set(fields) | {"n_agents", "policy"} == set(Params._fields)


def test_every_spec_field_has_a_key_or_is_built():
    fields = [f.field for _, f in schema.spec_keys()]
    assert len(fields) == len(set(fields))
    assert set(fields) | BUILT == {f.name for f in dataclasses.fields(Spec)}


def test_make_params_defaults_are_the_schema_s():
    p = config.make_params()
    assert float(p.sigma2) == np.float32(schema.DEFAULTS.noise.sigma2)
    assert float(p.inv_speed) == 0.0 and np.isinf(float(p.radius))
    assert np.isinf(float(p.budget)) and float(p.detect_threshold) == -np.inf
    assert bool(p.one_sided) and not bool(p.llr) and p.k.dtype == np.int32
    with pytest.raises(TypeError, match="unexpected keyword argument 'speeed'"):
        config.make_params(speeed=1.0)


def test_values_of_inverts_build():
    with initialize_config_module("nats_jax.conf", version_base="1.3"):
        cfg = compose("config", overrides=OVERRIDES)
    run = config.build(cfg)
    read = config.read(cfg)
    back = config.values_of(run.spec, run.params)
    for key in [k for k, _ in schema.param_keys()] + [k for k, _ in schema.spec_keys()]:
        want, got = read[key], back[key]
        if isinstance(want, list):
            want = tuple(want)
        if isinstance(want, float) or isinstance(want, tuple) and want and None not in want:
            np.testing.assert_allclose(got, want, rtol=1e-6, err_msg=key)
        else:
            assert got == want, key


def test_cell_keys_are_the_schema_s_columns_in_their_order():
    assert list(aggregate.CELL_KEYS.items()) == [
        ("policy", "policy.name"),
        ("n1", "grid.n1"),
        ("n2", "grid.n2"),
        ("k", "k"),
        ("J", "J"),
        ("sigma2", "noise.sigma2"),
        ("band_scale", "noise.band_scale"),
        ("noise_model", "noise.model"),
        ("mode", "sim.mode"),
        ("jitter", "sim.jitter"),
        ("latency", "sim.latency"),
        ("p_drop", "sim.p_drop"),
        ("alpha", "reward.alpha"),
        ("radius", "reward.radius"),
        ("mu_s", "mu_s"),
        ("estimate", "estimate"),
        ("sensing", "sensing.kind"),
        ("team", "team.kind"),
        ("targets", "world.targets"),
        ("risk", "reward.risk"),
        ("normalize", "reward.normalize"),
        ("threat_prior", "reward.threat_prior"),
        ("budget", "sim.budget"),
        ("detect_threshold", "noise.detect_threshold"),
        ("motion", "world.motion"),
        ("move_rate", "world.move_rate"),
        ("forget", "sbl.forget"),
        ("cost", "reward.cost"),
    ]


def test_every_key_declares_its_readers():
    """Each key names the parts of a run that read it (schema.READ_BY): a built-in
    policy or a component `config.READERS` knows. A key added without an entry fails
    here (a setting nothing reads would run as if unset)."""
    from nats_jax.policies import available

    keys = [k for k, _ in schema.leaves()]
    assert list(schema.READ_BY) == keys  # every key, in schema order
    for key, readers in schema.READ_BY.items():
        assert readers and len(set(readers)) == len(readers), key
        unknown = [r for r in readers if r not in config.READERS and r not in available()]
        assert not unknown, (key, unknown)
    # every component is somebody's reader
    used = {r for readers in schema.READ_BY.values() for r in readers}
    assert set(config.READERS) <= used


def test_spec_fields_checked_are_the_schema_s():
    """check_spec reads the Spec fields a key sets from the schema (no hand list): every
    Spec field but those build makes of several keys, and J_min (no key's)."""
    fields = {f for _, f, _ in schema.spec_fields()}
    assert fields == {f.name for f in dataclasses.fields(Spec)} - {
        "terrain", "sensor_options", "team", "J_min"
    }  # fmt: skip
