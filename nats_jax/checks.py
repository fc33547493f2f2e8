"""Checks of users' code inside the program: every decision a policy makes, and the
params a trial runs with against the program variant it was built for.

A policy is trusted to return a valid action index (types.Decide). A bad one would not
fail: JAX's gather clamps an index past the table, so an action A + 5 moves the agent
to the last cell and is recorded as is, and -1 reads as the failed-agent marker. So
`decide` (the simulator's one call of `Policy.decide`) checks, at trace time, what the
policy returns (one line naming the module where it is not one int index: a float, a
vector, an exception), and in the program, per decision, that the action lies in the
table, is valid for the deciding agent where it stands (`verdict`: the one mask,
`Sensor.valid_actions`, that the environment's step reads too), and that the belief it
was handed is finite, and so are the statistics of the readings it decides from (a sensor's
measure that returns NaN or inf is named as the culprit, READING). Each trial keeps
its first bad decision in `State.check` (FIELDS): a flag per
trial, nothing per step. `refuse` raises after the simulation with one line naming the
policy, the first bad trial, the decision and the value. `sim.check_actions=false`
(Spec.check_actions) leaves the per-decision check out of the program.

The program variant (`simulate.visible_source`) is fixed when the program is made, by
the params given to `simulate.make`; a trial run with params that need another one
(latency > 0 on the latency-0 program, drops on the no-drop one) would silently give
the other variant's actions. Likewise params that contradict the spec's static choices
(a move rate in a static world; latency in async mode with a policy that predicts
moving targets, which decides from running sums) would run as if unset, where
`config.validate` refuses them. `against` (at a trial's init and at every `step` and
`run` of `simulate.make`'s Env) raises at once for such params where they are known
(not traced: the CLI's ConfigError for the spec's choices), and otherwise flags every
trial (VARIANT, STATIC), always. So do params outside the rules `make` checks on the
host (`params_check`: k in [0, M]; PARAMS): they would run (k = 99 on 36 cells makes
every cell a target).
"""

from __future__ import annotations

import functools
import importlib

import jax
import jax.numpy as jnp
import numpy as np


def module_make(name: str, kind: str, error: type, signature: str):
    """(module, make) of a user's (or built-in) component module `name`; `error` (one line
    naming the module) when it cannot be imported or has no callable `make`. kind:
    "policy" or "sensor"; signature: the `make` it should have, for the message."""
    try:
        module = importlib.import_module(name)
    except Exception as e:  # an import error inside the module is the module's fault too
        raise error(
            f"{kind} module {name!r} cannot be imported ({type(e).__name__}: {e})"
        ) from None
    make = getattr(module, "make", None)
    if not callable(make):
        raise error(f"{kind} module {name!r} has no function {signature}")
    return module, make


class PolicyError(ValueError):
    """A policy name that names no built-in and no module with a valid `make`, or a
    policy that cannot act with the configured sensor, or misbehaves (str(): one line).
    Defined here, below `nats_jax.policies` (which re-exports it), so that the checks
    import no policy."""


FIELDS = ("what", "measurements", "agent", "value")  # State.check: int32 (4,) per trial
OK, RANGE, INVALID, BELIEF, VARIANT, READING, PARAMS, STATIC = range(8)  # what: 0 = nothing wrong


class ActionError(PolicyError):
    """A policy returned a bad action (or a non-finite belief) in some trial, or a trial
    ran on the wrong program variant; str() is one line."""


# The CLI's refusals of concrete params against the spec's static choices
# (`config.check_static_params`), which nats_jax.config registers here when it is
# imported: the checks import no config (config imports the policies, which import these).
HOST_CHECKS: list = []


def initial(spec, visible: str, params, predict: bool = False) -> jax.Array:
    """int32 (4,) the check of a trial before its first decision: `against` of
    `params_check`'s."""
    return against(params_check(spec, params), spec, visible, params, predict)


def against(check, spec, visible: str, params, predict: bool = False) -> jax.Array:
    """`check` (int32 (4,)) with the params a trial runs with checked against its program:
    VARIANT if they need another program variant than `visible`, STATIC if they
    contradict the spec's static choices (`contradicts`; predict: the policy predicts
    moving targets, `Policy.predict`). Where the params are concrete it raises at once
    instead, one line (ActionError; the CLI's ConfigError for the spec's choices)."""
    need = needs_other_variant(spec, visible, params)
    static = contradicts(spec, params, predict)
    if not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(params)):
        for host_check in HOST_CHECKS:  # (also inside a jit trace)
            host_check(spec, params, predict)
    if not isinstance(need, jax.core.Tracer) and bool(need):
        raise ActionError(_variant_message(spec, visible, params))
    what = jnp.where(need, VARIANT, jnp.where(static, STATIC, OK)).astype(jnp.int32)
    flag = jnp.stack([what, jnp.int32(0), jnp.int32(-1), jnp.int32(0)])
    return jnp.where((check[0] == OK) & (what != OK), flag, check)


def contradicts(spec, params, predict: bool):
    """bool (): params the spec's static choices leave unread (`config.check_static_params`
    refuses them where concrete): a move rate in a static world, latency in async mode
    with a policy that predicts moving targets."""
    moving = (params.move_rate > 0) & (spec.motion != "walk")
    return moving | ((params.latency > 0) & (spec.mode == "async" and predict))


def params_check(spec, params) -> jax.Array:
    """int32 (4,): PARAMS (value: k) where `params` break the rules `make` checks on the
    host (`config.validate`) that a trial would otherwise run with: k in [0, M]; else
    zeros. Where the params are concrete (not traced) a broken rule raises ConfigError
    at once (one line naming the key)."""
    from nats_jax.schema import ConfigError

    M = spec.M
    bad = (params.k < 0) | (params.k > M)
    if not isinstance(bad, jax.core.Tracer) and bool(bad):
        raise ConfigError("k", int(params.k), f"an integer in [0, M={M}]")
    flag = jnp.stack([jnp.int32(PARAMS), jnp.int32(0), jnp.int32(-1), params.k.astype(jnp.int32)])
    return jnp.where(bad, flag, jnp.zeros(4, jnp.int32))


def verdict(mask, a) -> jax.Array:
    """int32 (): OK, RANGE (a outside [0, A)) or INVALID (mask[a] false) of action a,
    mask bool (A,) the deciding agent's valid actions where it stands
    (`Sensor.valid_actions`). The one verdict: the closed loop's (`decide`) and the
    environment's step (`nats_jax.env`) both call it."""
    A = mask.shape[0]
    inside = (a >= 0) & (a < A)
    ok = mask[jnp.clip(a, 0, A - 1)]
    return jnp.where(inside, jnp.where(ok, OK, INVALID), RANGE).astype(jnp.int32)


def needs_other_variant(spec, visible: str, params):
    """bool (): whether params need a visibility source `visible` cannot serve (see
    `simulate.visible_source`: "history" serves any; "received" no latency in async
    mode; "pooled" neither latency in async mode nor drops)."""
    late = (params.latency > 0) & (spec.mode == "async")
    if visible == "history":
        return jnp.bool_(False)
    if visible == "received":
        return late
    return late | (params.p_drop > 0)


def _variant_message(spec, visible, params, trial=None) -> str:
    where = "" if trial is None else f" (trial {trial})"
    return (
        f"params need another program variant than {visible!r}{where}: "
        f"sim.latency={float(params.latency):g}, sim.p_drop={float(params.p_drop):g} in "
        f"{spec.mode} mode; make the program with the params it runs "
        f"(simulate.make(spec, params)), or with make(spec) for any params"
    )


def decide(policy, spec, key, view, params, belief):
    """(action int32 (), what int32 ()) of `policy.decide(key, view, params, belief)`:
    what is `action_check`'s. Raises PolicyError (one
    line naming the module) where decide raises or returns something that is not one
    integer index, at trace time."""
    name = spec.policy
    try:
        a = policy.decide(key, view, params, belief)
    except PolicyError:
        raise
    except Exception as e:  # the policy's own code failed while it was traced
        raise PolicyError(
            f"policy module {name!r}: decide(key, view, params, belief) raised "
            f"{type(e).__name__}: {_first_line(e)}"
        ) from None
    dtype, shape = getattr(a, "dtype", None), getattr(a, "shape", None)
    if isinstance(a, int) and not isinstance(a, bool):
        a = jnp.int32(a)
    elif dtype is None or not jnp.issubdtype(dtype, jnp.integer) or shape != ():
        got = f"{dtype} {shape}" if dtype is not None else type(a).__name__
        raise PolicyError(
            f"policy module {name!r}: decide returned {got}, not an integer action "
            f"index of shape () (e.g. jnp.argmax(scores))"
        )
    a = a.astype(jnp.int32)
    return a, action_check(policy, spec, a, view, params, belief)


def action_check(policy, spec, a, view, params, belief):
    """int32 () what of action `a` (int32 ()) applied from `view` and `belief`:
    `verdict`'s (RANGE: outside the table; INVALID: not valid for the agent where it
    stands, `Sensor.valid_actions`), or BELIEF (`belief` given and not finite), or
    READING (the view's statistics not finite); OK always when spec.check_actions is
    false. The event loop's step (`nats_jax.simulate.core`) calls it for every action it
    applies, whoever chose it."""
    if not spec.check_actions:
        return jnp.int32(OK)
    what = verdict(policy.sensor.valid_actions(view.agent, view.pos, params), a)
    if belief is not None:
        what = jnp.where((what == OK) & ~_finite(belief), BELIEF, what)
    # The statistics of the readings the agent decides from: a non-finite one is the
    # sensor's fault (its measure returned NaN or inf), not the policy's.
    what = jnp.where(_finite(getattr(view, "stats", None)), what, READING)
    return what.astype(jnp.int32)


def _finite(tree):
    """bool (): every float leaf of `tree` is finite (True for none)."""
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else True


def guard(pol, name: str, M: int):
    """`pol` with belief, estimate and belief_var refusing, at trace time, with one line
    naming the module, what raises or returns the wrong kind of value (estimate: bool
    (M,); belief_var: a float vector); decide is checked where it is called (`decide`).
    Values pass through unchanged."""

    def guarded(fn, label, check=None):
        @functools.wraps(fn)  # keeps the function's name and attributes
        def call(*args, **kwargs):
            try:
                out = fn(*args, **kwargs)
            except PolicyError:
                raise
            except Exception as e:  # the policy's own code failed while it was traced
                raise PolicyError(
                    f"policy module {name!r}: {label} raised {type(e).__name__}: {_first_line(e)}"
                ) from None
            if check is not None:
                want = check(out)
                if want:
                    got = getattr(out, "dtype", type(out).__name__)
                    raise PolicyError(
                        f"policy module {name!r}: {label} returned {got} "
                        f"{getattr(out, 'shape', '')}, not {want}"
                    )
            return out

        return call

    def estimate_ok(out):
        ok = getattr(out, "dtype", None) == jnp.bool_ and getattr(out, "shape", None) == (M,)
        return None if ok else f"a bool array of shape ({M},), the declared support"

    def var_ok(out):
        dtype, shape = getattr(out, "dtype", None), getattr(out, "shape", None)
        ok = dtype is not None and jnp.issubdtype(dtype, jnp.floating) and len(shape) == 1
        return None if ok else "a float vector of band variances (B,)"

    return pol._replace(
        belief=guarded(pol.belief, "belief(prec, hy, params)"),
        estimate=guarded(pol.estimate, "estimate(prec, hy, params, belief)", estimate_ok),
        belief_var=guarded(pol.belief_var, "belief_var(params)", var_ok),
    )


def merge(check, what, go, done, agent, action):
    """A trial's check after decisions `what` ((), or (J,) in a sync round) of agents
    `agent` with `action`, taken where `go`: the first bad one is kept."""
    what, go = jnp.ravel(what), jnp.ravel(go)
    agent = jnp.broadcast_to(agent, what.shape)
    action = jnp.broadcast_to(action, what.shape)
    bad = go & (what != OK)
    j = jnp.argmax(bad)  # the lowest agent index among a round's bad decisions
    new = jnp.stack([what[j], done, agent[j], action[j]]).astype(jnp.int32)
    return jnp.where((check[0] == OK) & bad[j], new, check)


def refuse(spec, check, trial0: int = 0, actions: int | None = None, who: str | None = None):
    """Raises ActionError (one line) if any trial's check (trials, 4) is bad, naming the
    first such trial (numbered from trial0), its decision and value; `actions`: the
    size of the policy's table, for the message; who: what took the decisions (default:
    the spec's policy)."""
    check = np.asarray(check).reshape(-1, len(FIELDS))
    bad = np.flatnonzero(check[:, 0] != OK)
    if not bad.size:
        return
    t = int(bad[0])
    what, done, agent, value = (int(x) for x in check[t])
    trial = trial0 + t
    if what == VARIANT:
        raise ActionError(
            f"trial {trial} ran with params that need another program variant than the "
            f"one its program was made for (latency > 0 or drops); make the program with "
            f"the params it runs (simulate.make(spec, params)), or with make(spec)"
        )
    if what == PARAMS:
        raise ActionError(
            f"trial {trial} ran with params outside their rules: k={value}, allowed an "
            f"integer in [0, M={spec.M}]; {bad.size} of {len(check)} trials are flagged"
        )
    if what == STATIC:
        raise ActionError(
            f"trial {trial} ran with params that contradict its spec's static choices "
            f"(world.move_rate > 0 with world.motion={spec.motion}, or sim.latency > 0 with "
            f"policy={spec.policy} in {spec.mode} mode), which would run as if unset; "
            f"change the spec (nats_jax.make refuses such params where they are known)"
        )
    if what == READING:
        raise ActionError(
            f"sensor {spec.sensing!r} returned a reading that is not finite (NaN or inf): "
            f"trial {trial}, agent {agent} decided from it after {done} "
            f"measurement{'' if done == 1 else 's'}; {bad.size} of {len(check)} trials have "
            f"one (its measure must return finite readings; sim.check_actions=false skips "
            f"this check)"
        )
    why = {
        RANGE: f"outside the action table{f' [0, {actions - 1}]' if actions else ''}",
        INVALID: "an action not valid for the agent where it stands (Sensor.valid_actions)",
        BELIEF: "decided from a belief that is not finite (NaN or inf)",
    }[what]
    skip = "" if who else " (sim.check_actions=false skips this check)"
    who = who or f"policy {spec.policy!r} returned"
    raise ActionError(
        f"{who} action {value} at trial {trial}, agent {agent}, "
        f"after {done} measurement{'' if done == 1 else 's'}: {why}; {bad.size} of "
        f"{len(check)} trials have a bad decision{skip}"
    )


def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else ""
