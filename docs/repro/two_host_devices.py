"""Minimal reproducer: LAPACK in a vmapped scan on two XLA CPU host devices (issue 20).

    JAX_PLATFORMS=cpu timeout 90 python docs/repro/two_host_devices.py lapack   # hangs
    JAX_PLATFORMS=cpu timeout 90 python docs/repro/two_host_devices.py matmul   # ends

A trial's scan runs 200 steps of a 64 x 64 Cholesky and triangular inverse (`lapack`:
jnp.linalg.cholesky + solve_triangular, LAPACK custom calls), vmapped over 64 trials,
the trial axis sharded over two forced host devices. `lapack` never ends (jax 0.10.2,
2-core CPU; with XLA_FLAGS=--xla_cpu_multi_thread_eigen=false too); `matmul` (the
same scan with matrix products only) ends in a second. See docs/results/region.md.
"""

import os
import sys
import time

os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax.sharding import Mesh, NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

mode = sys.argv[1] if len(sys.argv) > 1 else "lapack"  # lapack | matmul
B, R, steps = 64, 64, 200


def factor(K):
    if mode == "lapack":
        L = jnp.linalg.cholesky(K)
        return jax.scipy.linalg.solve_triangular(L, jnp.eye(R), lower=True)
    return K @ K


def trial(K):
    def body(c, _):
        W = factor(c)
        return jnp.eye(R) + 0.01 * W @ W.T, None

    return jax.lax.scan(body, K, None, length=steps)[0]


mesh = Mesh(jax.devices(), ("d",))
K = jax.device_put(jnp.broadcast_to(jnp.eye(R) * 2, (B, R, R)), NamedSharding(mesh, P("d")))
t = time.time()
jax.block_until_ready(jax.jit(jax.vmap(trial))(K))
print(f"{mode}: {jax.device_count()} devices, done in {time.time() - t:.1f} s")
