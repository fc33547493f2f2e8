"""Broken external policies for tests/test_user_code.py: `make` builds rnd and then
breaks one thing, chosen by the module's name (bad_policy_<what>, see WHAT)."""

import jax.numpy as jnp

from nats_jax.policies import rnd
from nats_jax.types import Policy

WHAT = (
    "past",
    "minus",
    "invalid",
    "nan",
    "float",
    "make_raises",
    "decide_raises",
    "estimate_float",
)


def make_broken(what: str):
    def make(spec, sensor) -> Policy:
        if what == "make_raises":
            raise RuntimeError("no such sensor")
        pol = rnd.make(spec, sensor)
        A = pol.table.any_valid.shape[0]
        first_invalid = int(jnp.argmin(jnp.asarray(pol.table.any_valid)))
        inner = pol.decide

        def decide(key, view, params, belief=None):
            a = inner(key, view, params, belief)
            late = view.count >= 1  # the agent's second decision on: the first are fine
            if what == "past":
                return jnp.where(late, A + 5, a)
            if what == "minus":
                return jnp.where(late, -1, a)
            if what == "invalid":
                return jnp.where(late, first_invalid, a)
            if what == "float":
                return a.astype(jnp.float32)
            if what == "decide_raises":
                raise ValueError("decide is not ready")
            return a

        belief = pol.belief
        if what == "nan":

            def belief(prec, hy, params):
                return tuple(x * jnp.nan for x in pol.belief(prec, hy, params))

        estimate = pol.estimate
        if what == "estimate_float":

            def estimate(prec, hy, params, belief=None):
                return pol.estimate(prec, hy, params, belief).astype(jnp.float32)

        return pol._replace(decide=decide, belief=belief, estimate=estimate)

    return make
