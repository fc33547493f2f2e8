"""Components declare themselves in one place: what a policy needs and how it shows are
fields of its Policy (`nats_jax.types.Policy`), a sensor's hints are on its Sensor;
the figures, the tables and the batching read them, and no module outside a
component tests its name. Their callable fields have named contracts (a Protocol per
field, its signature and shapes), and a part that is not there is `EMPTY`."""

import ast
import dataclasses
import inspect
import os
import re
import types as pytypes
import typing
from collections.abc import Callable

import jax
import pytest

from nats_jax import aggregate, config, env, loop, plots, sensing, simulate
from nats_jax.policies import available, declared
from nats_jax.sensing import pyramid, region, team
from nats_jax.types import EMPTY, Empty, Policy, Spec, TeamSpec
from nats_jax.world import make_grid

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


# ---- named contracts of the callable fields ------------------------------------------
CONTRACTED = (
    sensing.Sensor, sensing.BeliefModel, sensing.Hints, Policy, loop.Clip, loop.Keep,
    loop.Seen, loop.Scoring, loop.World, simulate.Env, simulate.Core, env.SearchEnv,
)  # fmt: skip
SMALL = Spec(n1=4, n2=4, J=2, T=6)


def _contract(hint):
    """The Protocol a field's type names (None stripped), else None."""
    if typing.get_origin(hint) in (typing.Union, pytypes.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = args[0] if len(args) == 1 else None
    is_protocol = isinstance(hint, type) and getattr(hint, "_is_protocol", False)
    return hint if is_protocol and "__call__" in vars(hint) else None


def _instances():
    """(tuple type, a built instance) of every contracted tuple: the built-in sensors,
    every built-in policy, the loop's components, a closed loop and an environment."""
    grid = make_grid(SMALL.n1, SMALL.n2)
    teams = dataclasses.replace(SMALL, team=TeamSpec(("ground", "aerial"), (1.0,) * 2, (1.0, 2.0)))
    sensors = [pyramid.make(SMALL, grid), region.make(SMALL, grid), team.make(teams, grid)]
    out = [(sensing.Sensor, x) for x in sensors]
    out += [(sensing.BeliefModel, x.model) for x in sensors] + [(sensing.Hints, sensors[1].hints)]
    out += [(Policy, declared(Spec(policy=n))) for n in available()]
    model = sensors[0].model
    out += [(loop.Clip, loop.clip_part(k, True)) for k in (False, True)]
    out += [(loop.Keep, loop.keep_part(k)) for k in (False, True)]
    out += [
        (loop.Seen, loop.seen_part(n, model, clip_belief=False, forget=None, cells=None, M=16))
        for n in simulate.VISIBLE
    ]
    out += [(loop.Scoring, loop.scoring(k, lambda stats, clip, params, belief=None: None))
            for k in ("llr", "policy", None)]  # fmt: skip
    out += [(loop.World, loop.world_part(w, 4, 4, 3)) for w in (False, True)]
    params = config.make_params()
    out += [(simulate.Env, simulate.make(SMALL, params))]
    out += [
        (simulate.Core, simulate.core(simulate.Simulator(SMALL))),
        (env.SearchEnv, env.make_env(SMALL, params)),
    ]
    return out


def test_every_callable_field_has_a_named_contract():
    bare = []
    for cls in CONTRACTED:
        for field, hint in typing.get_type_hints(cls).items():
            if hint is Callable or Callable in typing.get_args(hint):  # bare, or | None
                bare.append(f"{cls.__name__}.{field}: {hint}")
    for cls, x in _instances():
        hints = typing.get_type_hints(cls)
        for field in cls._fields:
            value = getattr(x, field)
            if callable(value) and not isinstance(value, type) and _contract(hints[field]) is None:
                bare.append(f"{cls.__name__}.{field}: {hints[field]} holds a callable")
    assert not bare, bare


def _fits(fn, contract, n_varargs: int):
    """fn can be called as the contract says: with its required positional parameters,
    with all of them, and with each optional one by its name."""
    params = list(inspect.signature(contract.__call__).parameters.values())[1:]
    have = inspect.signature(fn)
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        have.bind(*range(n_varargs))
        return
    pos = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    required = [p for p in pos if p.default is p.empty]
    have.bind(*range(len(required)))
    have.bind(*range(len(pos)))
    for p in pos[len(required) :]:
        have.bind(*range(len(required)), **{p.name: None})


def test_built_in_values_fit_their_contracts():
    checked, wrong = 0, []
    for cls, x in _instances():
        hints = typing.get_type_hints(cls)
        for field in cls._fields:
            contract, value = _contract(hints[field]), getattr(x, field)
            if contract is None or value is None:
                continue
            n = 4 if cls is Policy and x.clip else 3  # belief(*stats, params[, clip])
            try:
                _fits(value, contract, n)
            except TypeError as e:
                wrong.append(f"{cls.__name__}.{field} ({contract.__name__}): {e}")
            checked += 1
    assert not wrong, wrong
    assert checked > 150  # every field of every instance above was seen


def test_a_part_that_is_not_there_is_empty():
    assert jax.tree.leaves(EMPTY) == [] and EMPTY == ()
    assert isinstance(jax.jit(lambda x: x)(EMPTY), Empty)  # rebuilt, still an Empty
    sim = simulate.Simulator(SMALL, visible="pooled")
    s = jax.eval_shape(sim.init, jax.random.PRNGKey(0), config.make_params())
    assert isinstance(s.log, Empty) and isinstance(s.rx, Empty) and s.history is None
    s = jax.eval_shape(simulate.Simulator(SMALL, visible="history").init, jax.random.PRNGKey(0),
                       config.make_params())  # fmt: skip
    assert isinstance(s.log, loop.Log) and s.history is not None


def test_no_empty_tuple_stands_for_an_absent_part():
    """In the loop's modules `()` is a shape (an argument of a call), never a part."""
    hits = []
    for rel in ("nats_jax/loop.py", "nats_jax/simulate.py"):
        tree = ast.parse(open(os.path.join(REPO, rel)).read())
        for node in ast.walk(tree):
            for child in ast.iter_child_nodes(node):
                empty = isinstance(child, ast.Tuple) and not child.elts
                if empty and not (isinstance(node, ast.Call) and child in node.args):
                    hits.append(f"{rel}:{child.lineno}")
    assert not hits, hits
