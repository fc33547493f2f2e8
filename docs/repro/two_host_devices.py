"""Minimal reproducer: library calls in a vmapped scan on two XLA CPU host devices.

    JAX_PLATFORMS=cpu timeout 90 python docs/repro/two_host_devices.py lapack     # hangs
    JAX_PLATFORMS=cpu timeout 90 python docs/repro/two_host_devices.py cholesky   # hangs
    JAX_PLATFORMS=cpu timeout 90 python docs/repro/two_host_devices.py trsm       # hangs
    JAX_PLATFORMS=cpu timeout 90 python docs/repro/two_host_devices.py loop       # ends
    JAX_PLATFORMS=cpu timeout 90 python docs/repro/two_host_devices.py matmul     # ends

A trial's scan runs 200 steps of a 64 x 64 factor, vmapped over 64 trials, the trial axis
sharded over two forced host devices: `lapack` is jnp.linalg.cholesky +
solve_triangular, `cholesky` and `trsm` each alone (LAPACK's potrf custom call, XLA
CPU's triangular solve), `loop` region's own K factor (`region.inverse_cholesky`:
looped 8 x 8 leaves and matrix products, no library call), `matmul` products only.
With jax 0.10.2 on a 2-core CPU the first three never end (also with
XLA_FLAGS=--xla_cpu_multi_thread_eigen=false), the last two end in seconds. Region
sensing therefore factors K with `inverse_cholesky` alone and runs on every host
device. See docs/results/region.md.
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

mode = sys.argv[1] if len(sys.argv) > 1 else "lapack"  # lapack | cholesky | trsm | loop | matmul
B, R, steps = 64, 64, 200


def factor(K):
    if mode == "lapack":
        L = jnp.linalg.cholesky(K)
        return jax.scipy.linalg.solve_triangular(L, jnp.eye(R), lower=True)
    if mode == "cholesky":
        return jnp.linalg.cholesky(K)
    if mode == "trsm":
        return jax.scipy.linalg.solve_triangular(jnp.tril(K), jnp.eye(R), lower=True)
    if mode == "loop":
        from nats_jax.sensing.region import inverse_cholesky

        return inverse_cholesky(K)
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
