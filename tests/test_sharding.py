"""The trial axis sharded over several local devices gives the arrays of one device.

Two CPU host devices (XLA_FLAGS=--xla_force_host_platform_device_count=2) stand in for
GPUs; each run is a fresh process, since the device count is fixed when JAX starts.
"""

import os
import subprocess
import sys

import numpy as np

from nats_jax.simulate import Record

SCRIPT = r"""
import sys
import jax
import numpy as np
from nats_jax.config import make_params
from nats_jax.runner import run_cells
from nats_jax.types import Spec

assert jax.local_device_count() == int(sys.argv[2]), jax.devices()
spec = Spec(n1=9, n2=8, J=3, T=30)
cells = [make_params(k=2), make_params(k=4, sigma2=0.02, p_drop=0.2)]
res = run_cells(spec, cells, [0, 5], trials=5)  # 5 trials: rounded up to 6 and cut
np.savez(sys.argv[1], **{f"{c}_{name}": np.asarray(getattr(r.records, name))
                         for c, r in enumerate(res) for name in r.records._fields
                         if getattr(r.records, name) is not None})
"""


REGION = r"""
import sys
import jax
import numpy as np
from nats_jax import config
from nats_jax.runner import run_cells

assert jax.local_device_count() == int(sys.argv[2]), jax.devices()
run = config.build({"grid": {"n1": 6, "n2": 6}, "T": 12, "k": 2, "J": 2,
                    "sensing": {"kind": "region"}, "sbl": {"gamma0": 1e4},
                    "noise": {"model": "gaussian", "sigma2": 0.5}})
res = run_cells(run.spec, [run.params], [3], trials=40)  # 32 per device, then 8
np.savez(sys.argv[1], **{f"0_{name}": np.asarray(getattr(res[0].records, name))
                         for name in res[0].records._fields
                         if getattr(res[0].records, name) is not None})
"""


def _run(tmp_path, devices: int, script: str = SCRIPT) -> dict:
    out = tmp_path / f"d{devices}.npz"
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        NATS_JAX_COMPILE_CACHE="off",
        XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
    )
    subprocess.run(
        [sys.executable, "-c", script, str(out), str(devices)],
        env=env,
        check=True,
        cwd=tmp_path,
        timeout=600,
    )
    with np.load(out) as f:
        return {k: f[k] for k in f.files}


def test_two_host_devices_equal_one(tmp_path):
    one, two = _run(tmp_path, 1), _run(tmp_path, 2)
    static = [f for f in Record._fields if f not in ("truth", "est")]  # walk only
    assert one.keys() == two.keys() and len(one) == 2 * len(static)
    for k in one:
        np.testing.assert_array_equal(one[k], two[k], err_msg=k)
    assert one["0_full"].shape == (5, 30)


def test_region_on_two_host_devices_equals_one(tmp_path):
    """Region sensing runs on two host devices (its K factor makes no library call;
    LAPACK's stalled there, docs/repro/two_host_devices.py) and gives one device's
    arrays: REGION_CHUNK trials per device either way, so the same float32 rounding."""
    one, two = _run(tmp_path, 1, REGION), _run(tmp_path, 2, REGION)
    assert one.keys() == two.keys() and one["0_full"].shape == (40, 12)
    for k in one:
        np.testing.assert_array_equal(one[k], two[k], err_msg=k)


def test_default_is_one_host_device_per_core(tmp_path):
    """Without XLA_FLAGS, nats_jax.use_host_devices() (the CLI's and the benchmark's
    call) gives one CPU host device per core (at most 8); an XLA_FLAGS that sets the
    count is left alone; importing nats_jax alone changes no environment variable."""
    plain = "import os; e = dict(os.environ); import nats_jax; print(e == dict(os.environ))"
    env0 = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", plain], env=env0, check=True, capture_output=True, text=True
    )
    assert out.stdout.split() == ["True"]
    code = (
        "import nats_jax; nats_jax.use_host_devices(); import jax, os; "
        "print(jax.local_device_count(), len(os.sched_getaffinity(0)))"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        check=True,
        cwd=tmp_path,
        capture_output=True,
        text=True,
    ).stdout.split()
    assert int(out[0]) == min(int(out[1]), 8)
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        check=True,
        cwd=tmp_path,
        capture_output=True,
        text=True,
    ).stdout.split()
    assert out[0] == "1"
