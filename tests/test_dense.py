"""The dense belief through the whole simulator: NATS on the pyramid's one-hot rows
with the dense SBL forms (`sensing.pyramid.make(..., dense=True)`: (M, M) Cholesky E-step, the
draw mu + L^-T z, the Woodbury reward over each action's 12 rows) gives the curves of
the diagonal belief.

Both beliefs are the same in exact arithmetic, but many actions tie exactly (views of
unread cells), and the dense reward sums each action's error over all M cells in its
own order, so its ties differ in the last bits and the first argmin would pick another
tied action. The check therefore runs in float64 and chooses, for both beliefs, the
first action whose L is within TOL of the smallest (relative to it; float32: 1e-5):
rounding of either path (~1e-15, ~1e-7) cannot move a choice then, so the two runs
must make the same decisions and record the same curves, trial by trial. (With no
band, 4 of 64 trials in float64 and 7 of 64 in float32 part at a tie.)

Trials run one by one (one jitted trial, no vmap): batched over trials, the (M, M)
LAPACK Cholesky inside the event loop can hang XLA's CPU runtime (jax 0.10.2; a
64-trial float64 batch never finished in 10 minutes, the same trials one by one take
14 s; README, region sensing).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nats_jax import config
from nats_jax.policies import nats
from nats_jax.sensing import pyramid
from nats_jax.simulate import make, trial_keys
from nats_jax.types import policy
from nats_jax.world import make_grid

TOL = {"float64": 1e-9, "float32": 1e-5}  # relative band of L treated as a tie


def _policy(spec, grid, dense, tol):
    p = nats.parts(spec, pyramid.make(spec, grid, dense=dense))

    def decide(key, view, post, params):
        L = jnp.where(p.valid_of(view, params), p.expected(key, view, post, params), jnp.inf)
        low = jnp.min(L)
        return jnp.argmax(L <= low + tol * jnp.abs(low)).astype(jnp.int32)

    return policy(p.table, p.belief, decide, nats.sbl_estimate, p.belief_var, sensor=p.sensor)


def _run(run, dense, tol):
    grid = make_grid(run.spec.n1, run.spec.n2, run.spec.cell_size)
    env = make(run.spec, run.params, policy=_policy(run.spec, grid, dense, tol))
    trial = jax.jit(env.rollout)
    recs = [trial(key, run.params)[1] for key in trial_keys(3, run.trials)]
    return jax.tree.map(lambda *xs: np.stack(xs), *recs)


@pytest.mark.parametrize(
    "mode,precision", [("async", "float64"), ("sync", "float64"), ("async", "float32")]
)
def test_dense_belief_gives_the_diagonal_curves(request, mode, precision):
    if precision == "float64":
        request.getfixturevalue("x64")
    cfg = {"grid": {"n1": 8, "n2": 8}, "T": 32, "J": 2, "k": 3, "trials": 16}
    run = config.build({**cfg, "sim": {"mode": mode}, "precision": precision})
    diag, dense = (_run(run, d, TOL[precision]) for d in (False, True))
    assert np.asarray(diag.partial).dtype == np.dtype(precision)
    np.testing.assert_array_equal(np.asarray(dense.action), np.asarray(diag.action))
    np.testing.assert_array_equal(np.asarray(dense.full), np.asarray(diag.full))
    np.testing.assert_array_equal(np.asarray(dense.found), np.asarray(diag.found))
    curve = np.asarray(diag.full).mean(axis=0)
    assert curve[-1] > curve[0]  # a run that learns something, not an empty one
