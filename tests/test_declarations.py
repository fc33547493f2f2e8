"""Components declare themselves in one place: what a policy needs and how it shows are
fields of its Policy (`nats_jax.types.Policy`), a sensor's hints are on its Sensor;
the figures, the tables and the batching read them, and no module outside a
component tests its name."""

import os
import re

import pytest

from nats_jax import aggregate, plots, sensing
from nats_jax.policies import available, declared
from nats_jax.types import Spec

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
NAMES = sorted(set(available()) | set(sensing.BUILTIN))
# A comparison of a string with a built-in's name: `x == "region"`, `"point" != y`.
QUOTED = "|".join(re.escape(n) for n in NAMES)
NAME_TEST = re.compile(rf"""(==|!=)\s*["']({QUOTED})["']|["']({QUOTED})["']\s*(==|!=)""")
GONE = ("STATIC_NOISE_MODEL", "uses_clip", "as_sensor", "_takes_sensor", "_MOVED")


def _sources():
    for top in ("nats_jax", "hydra_plugins"):
        for root, _, files in os.walk(os.path.join(REPO, top)):
            for f in files:
                if f.endswith(".py"):
                    path = os.path.join(root, f)
                    yield os.path.relpath(path, REPO), open(path).read()


def test_no_module_tests_a_built_in_name_outside_its_own():
    hits = []
    for rel, text in _sources():
        own = os.path.splitext(os.path.basename(rel))[0]
        for m in NAME_TEST.finditer(text):
            name = m.group(2) or m.group(3)
            if name != own:
                line = text[: m.start()].count("\n") + 1
                hits.append(f"{rel}:{line}: {m.group(0)}")
    assert not hits, hits


def test_the_older_declarations_and_shims_are_gone():
    hits = [f"{rel}: {g}" for rel, text in _sources() for g in GONE if g in text]
    hits += [rel for rel, text in _sources() if "policies" in rel and "NEEDS =" in text]
    assert not hits, hits


def test_the_name_test_pattern_sees_a_name_test():
    assert NAME_TEST.search('if cell["sensing"] == "region":')
    assert NAME_TEST.search("if 'point' != spec.policy:")
    assert not NAME_TEST.search('name = "region"')


@pytest.mark.parametrize("name", available())
def test_every_built_in_policy_declares_how_it_shows(name):
    pol = declared(Spec(policy=name))
    assert pol.label and pol.color
    assert plots._style(name)[:2] == (pol.label, pol.color)


def test_labels_and_colours_are_distinct():
    shown = [(p.label, p.color) for p in (declared(Spec(policy=n)) for n in available())]
    assert len({label for label, _ in shown}) == len(shown)
    assert len({color for _, color in shown}) == len(shown)


def test_what_policies_need_is_on_the_policy():
    need = {n: declared(Spec(policy=n)) for n in available()}
    cells = {"bints", "nats_exact", "nats_track", "rsi"}
    assert {n for n, p in need.items() if p.needs == "cells"} == cells
    assert {n for n, p in need.items() if p.clip} == {"nats_exact", "nats_track"}
    static = {"nats_exact", "nats_track", "rsi"}
    assert {n for n, p in need.items() if p.static_noise_model} == static
    assert {n for n, p in need.items() if p.predict} == {"nats_track"}
    teams = {"nats", "point", "rnd", "rsi", "star", "cast"}
    assert {n for n, p in need.items() if p.teams} == teams


def test_a_policy_the_figures_cannot_build_shows_by_its_name():
    assert plots._style("no_such.policy_module") == ("no_such.policy_module", None, "-")


def test_band_scales_are_the_sensor_s_hint():
    assert aggregate._band_scale_applies("pyramid") is True
    assert aggregate._band_scale_applies("region") is False
    assert aggregate._band_scale_applies("no_such.sensor_module") is True
