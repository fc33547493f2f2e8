"""BinTS: binary Thompson sampling with a Bernoulli prior that knows k (model §5).

Belief. Every cell independently holds beta_m in {0, mu_s} with prior
P(beta_m = mu_s) = k/M. A reading y of cell m with belief variance s has the
Gaussian likelihood N(y; beta_m, s), so the posterior log-odds of cell m depend on
the data only through the sufficient statistics prec_m = sum 1/s, hy_m = sum y/s:
    lo_m = logit(k/M) + mu_s * hy_m - mu_s^2 / 2 * prec_m,   pi_m = sigmoid(lo_m).
(The world's one-sided clipped noise is not what this belief assumes; like NATS it
uses the Gaussian likelihood with the depth-aware band variances.)

pi in {0, 1}: lo is clipped to [-LOGIT_CLIP, LOGIT_CLIP] = [-30, 30]. That makes
k = 0 and k = M (logit = -inf / +inf) exact in sign (the MAP is all-empty / all-full
whatever the data) without inf or NaN anywhere, and keeps every threshold below
finite. It only changes the reward of cells whose posterior is already more certain
than 1 - 1e-13, for which the Thompson sample disagrees with the MAP with probability
below e^-30 and the slot error probabilities are ~0 either way.

Decision. Thompson sample beta_t,m = mu_s * Bernoulli(pi_m) (independent cells). The
reward of an action is minus the expected number of misclassified cells of the MAP
estimate after its readings, taking beta_t as the truth and y ~ N(beta_t,c, s):
- a slot (c, s): the updated MAP is "target" iff y > th with
  th = mu_s/2 - (s/mu_s) lo_c, so P(err | beta_t = mu_s) = Phi((th - mu_s)/sqrt(s))
  and P(err | beta_t = 0) = 1 - Phi(th/sqrt(s));
- every cell outside the view counts 1 iff beta_t and the current MAP (lo > 0)
  disagree.
The view's cells are distinct, so the expected count is sum_m cur_m +
sum_q valid_q (err[c_q, s_q] - cur_{c_q}); the first sum is the same for every action
and is dropped, the second is an (M, B) table summed by `reward.make_view_sum`.
Argmin over valid actions, ties to the lowest index. Travel (alpha) is a NATS score
term and is ignored.

Estimate (model §8 "each policy's own"): the MAP, pi_m > 1/2, from pooled statistics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import ndtr

from nats_jax import reward
from nats_jax.sensing import Sensor, pyramid
from nats_jax.types import Params, Policy, Spec, View, policy
from nats_jax.world import N_BANDS

LOGIT_CLIP = 30.0  # |posterior log-odds| bound; sigmoid(30) = 1 - 9e-14


def log_odds(prec, hy, params: Params, M: int):
    """(..., M) clipped posterior log-odds of beta_m = mu_s under the Bernoulli(k/M) prior."""
    k = params.k.astype(hy.dtype)
    prior = jnp.log(k) - jnp.log(M - k)  # +-inf at k in {0, M}; the clip makes it +-30
    lo = prior + params.mu_s * hy - 0.5 * params.mu_s**2 * prec
    return jnp.clip(lo, -LOGIT_CLIP, LOGIT_CLIP)


def posterior(prec, hy, params: Params, M: int):
    """(..., M) posterior P(beta_m = mu_s | data)."""
    return jax.nn.sigmoid(log_odds(prec, hy, params, M))


def error_table(beta_t, lo, band_var, mu_s):
    """(M, B) change of the expected misclassification count of the MAP when cell m gets
    one reading of band b: P(err after | beta_t) - [beta_t != current MAP]."""
    s = band_var[None, :]
    th = 0.5 * mu_s - (s / mu_s) * lo[:, None]
    sd = jnp.sqrt(s)
    is_t = (beta_t > 0)[:, None]
    after = jnp.where(is_t, ndtr((th - mu_s) / sd), ndtr(-th / sd))
    cur = (is_t != (lo > 0)[:, None]).astype(after.dtype)
    return after - cur


def make(spec: Spec, sensor: Sensor) -> Policy:
    table, grid = sensor.table, sensor.grid
    M = grid.M
    view_sum = pyramid.view_sum(grid, table, N_BANDS)
    belief_var = sensor.belief_var

    def belief(prec, hy, params: Params):
        return log_odds(prec, hy, params, M)

    def decide(key, view: View, lo, params: Params):
        bt = jnp.where(jax.random.bernoulli(key, jax.nn.sigmoid(lo)), params.mu_s, 0.0)
        d = view_sum(error_table(bt.astype(lo.dtype), lo, belief_var(params), params.mu_s))
        valid = sensor.valid_actions(view.agent, view.pos, params)
        return reward.argmax_first(jnp.where(valid, -d, -jnp.inf))

    def estimate(lo, params: Params):
        return lo > 0

    return policy(
        table, belief, decide, estimate, belief_var, sensor=sensor,
        needs="cells",  # the belief reads per-cell sums (refused with other sensors)
        label="BinTS", color="tab:purple",
    )  # fmt: skip
