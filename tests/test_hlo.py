"""nats_jax.hlo: a compiled program's kernels, charged to the code that traced them."""

import jax
import jax.numpy as jnp

from nats_jax import hlo, sbl


def _compiled_text(f, *args):
    return jax.jit(f).lower(*args).compile().as_text()


def test_profile_charges_sbl_and_counts_each_kernel_once():
    prec = jnp.linspace(0.0, 3.0, 64)
    hy = jnp.linspace(-1.0, 1.0, 64)
    prof = hlo.profile(_compiled_text(lambda p, h: sbl.posterior_diag(p, h, em_iters=5), prec, hy))
    assert prof["kernels"] > 0
    # Every kernel is charged once, in each of the two tables.
    assert sum(prof["module"].values()) == prof["kernels"]
    assert sum(prof["phase"].values()) == prof["kernels"]
    # The EM is sbl.py's; nothing here runs in the loop's files.
    assert prof["module"].get("sbl.py", 0) > 0
    assert set(prof["phase"]) == {"other"}


def test_profile_of_a_bigger_program_has_more_kernels():
    x = jnp.arange(16.0)
    one = hlo.profile(_compiled_text(lambda v: sbl.support_estimate(v), x))
    two = hlo.profile(
        _compiled_text(
            lambda v: sbl.posterior_diag(v, v, em_iters=3)[0] + sbl.support_estimate(v), x
        )
    )
    assert two["kernels"] > one["kernels"]
