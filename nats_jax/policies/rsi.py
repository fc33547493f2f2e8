"""RSI: Region Sensing Index (Ma, Garnett, Schneider, AAAI 2017), per agent (model §5).

Modelling choices (model §5 leaves these open; each is tested):

1. One-target belief. RSI's belief is over the location of ONE not-yet-declared
   target, uniform a priori over the cells not declared. The likelihood of "that
   target is at m" is Gaussian with the belief's (depth-aware) band variances: cell m
   holds lam = mu_s, every other undeclared cell 0, every declared cell lam. Relative
   to "cell m empty", the data enter only through the sufficient statistics:
       l_m = lam * hy_m - lam^2 / 2 * prec_m,   pi_m = softmax over undeclared m of l.
   With one-hot readings the declared cells' readings (explained by lam under every
   remaining hypothesis) are the same factor for all hypotheses, so "accounting for
   a declared target's signal in the likelihood" is exactly excluding the cell from
   the hypotheses. Other undeclared targets are ignored (taken as 0): that is RSI's
   single-target approximation, the reason the paper gives for its drop at k = 5.
   The world's one-sided clipped noise is not what this belief assumes. A consequence
   of the one-target model: two undeclared cells with comparable evidence share the
   posterior (pi ~ 1/2 each), so neither is declared until further readings separate
   their scores by log(19); the information gain, largest at p1 = 1/2, sends the agents
   back to them.

2. Declarations. While fewer than k cells are declared and max pi > 1 - ERR
   (ERR = 0.05) over the undeclared cells, the argmax (ties: lowest index) is
   declared and pi is recomputed over the rest. The declared set is a pure function
   of (prec, hy, k), recomputed from scratch by a `lax.while_loop` (at most k + 1
   steps of O(M)) at every decision and for the estimate, so a declaration that later
   data contradict is withdrawn. k is traced. (An equivalent loop-free form, a stable
   descending sort of l and a reverse cumulative log-sum-exp, was 4x slower on CPU:
   XLA's batched sort dominates.)

3. Information gain of a view. model §5's closed form, with p1 = sum of pi over the
   view's valid cells, p0 = 1 - p1, lam = mu_s, sigma = sqrt(sigma2) (band 0):
       IG = -p0 log(p0 phi(0) + p1 phi(lam/sigma)) - p1 log(p0 phi(lam/sigma) + p1 phi(0)).
   The view is scored as one region; depth enters through the posterior (the band
   weights of prec and hy), not through sigma. phi(lam/sigma) ~ 1e-44 at the defaults
   (below float32's normal range) and p in {0, 1} are handled without inf or NaN
   (see `info_gain`). Argmax over valid actions, ties to the lowest index;
   deterministic (key unused). Ties are float ties: views tied in exact arithmetic
   (the same pi values in another order) can differ in the last bit of their float32
   sums, and then that bit decides.

4. After k declarations (or with k = 0) the decision rule goes on unchanged with the
   belief over a hypothetical further target among the undeclared cells; the estimate
   no longer changes unless data withdraw a declaration. If every cell is declared
   (k = M) pi is all 0, every view has the IG of p1 = 0 and the lowest valid action
   is taken.

5. Multi-agent extension: each agent runs single-agent RSI on the data visible to it;
   there is no coordination and no randomness, so agents with the same data duplicate
   each other's actions (all J agents take the same first action).

6. Travel (alpha) is a NATS score term and is ignored.

Estimate (model §8 "each policy's own"): the declared set from pooled statistics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nats_jax import reward
from nats_jax.sensing import Sensor
from nats_jax.types import Params, Policy, Spec, View, policy

ERR = 0.05  # declare a target when its posterior exceeds 1 - ERR


def scores(prec, hy, mu_s):
    """(M,) log-likelihood ratio l_m of "the target is at m" against "cell m is empty"."""
    return mu_s * hy - 0.5 * mu_s**2 * prec


def declared(prec, hy, params: Params, err: float = ERR):
    """bool (M,): cells declared as targets (choice 2 of the module docstring).

    model §5's loop itself: while fewer than k are declared and the largest posterior
    over the undeclared cells exceeds 1 - err, declare its argmax. A `lax.while_loop`
    (O(M) per step) that stops after at most min(k, M) + 1 steps; under vmap it runs
    until every trial of the batch has stopped, finished trials standing still.
    """
    l = scores(prec, hy, params.mu_s)
    M = l.shape[-1]
    log_keep = jnp.log1p(-err)

    def step(carry):
        out, n, _ = carry
        lm = jnp.where(out, -jnp.inf, l)
        j = jnp.argmax(lm)  # ties: lowest index
        top = lm[j]
        # log max pi = top - logsumexp(lm), with top as the shift (top is finite here).
        lse = top + jnp.log(reward.fixed_sum(jnp.exp(lm - jnp.where(jnp.isfinite(top), top, 0.0))))
        ok = (n < params.k) & (n < M) & (top - lse > log_keep)
        return out | (ok & (jnp.arange(M) == j)), n + ok.astype(jnp.int32), ok

    out0 = jnp.zeros(l.shape, bool)
    out, _, _ = jax.lax.while_loop(lambda c: c[2], step, (out0, jnp.int32(0), jnp.bool_(True)))
    return out


def belief(prec, hy, params: Params, err: float = ERR):
    """(declared bool (M,), pi (M,)): the declared set and the posterior of the next
    target's location over the undeclared cells."""
    l = scores(prec, hy, params.mu_s)
    out = declared(prec, hy, params, err)
    top = jnp.max(jnp.where(out, -jnp.inf, l))
    e = jnp.where(out, 0.0, jnp.exp(l - jnp.where(jnp.isfinite(top), top, 0.0)))
    return out, e / jnp.maximum(reward.fixed_sum(e), jnp.finfo(e.dtype).tiny)


def info_gain(p1, lam, sigma):
    """model §5 closed-form information gain of a region with prior mass p1 (any shape).

    Linear-space mixture densities, each floored at the smallest normal float before
    the log: phi(lam/sigma) may underflow (1e-44 at the defaults), and a density only
    meets the floor when its weight p0 or p1 is 0 or itself below float32's normal
    range, so the floor changes a result by less than 1e-35, while p in {0, 1} and
    flushed denormals give no inf or NaN (0 log 0 = 0).
    Two logs per view (a log-space form with logaddexp was the bulk of a decision).
    """
    p1 = jnp.clip(p1, 0.0, 1.0)
    p0 = 1.0 - p1
    phi0 = 1.0 / jnp.sqrt(2.0 * jnp.pi)
    phir = phi0 * jnp.exp(-0.5 * (lam / sigma) ** 2)
    tiny = jnp.finfo(p1.dtype).tiny
    t0 = jnp.log(jnp.maximum(p0 * phi0 + p1 * phir, tiny))
    t1 = jnp.log(jnp.maximum(p0 * phir + p1 * phi0, tiny))
    return -p0 * t0 - p1 * t1


def make(spec: Spec, sensor: Sensor) -> Policy:
    table = sensor.table
    belief_var = sensor.belief_var

    def decide(key, view: View, post, params: Params):
        # The view's mass ignores bands: pi summed over the agent's candidates' cells.
        mass = sensor.candidate_sum(post[1], view.agent, view.pos, params)
        act = sensor.valid_actions(view.agent, view.pos, params)
        ig = info_gain(mass, params.mu_s, jnp.sqrt(params.sigma2))
        return reward.argmax_first(jnp.where(act, ig, -jnp.inf))

    def estimate(post, params: Params):
        return post[0]

    return policy(
        table, belief, decide, estimate, belief_var, sensor=sensor,
        needs="cells",  # the belief reads per-cell sums (refused with other sensors)
        static_noise_model=True,  # one program per noise model (batch.plan): not traced
        label="RSI", color="tab:red", teams=True,
    )  # fmt: skip
