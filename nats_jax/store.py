"""Result files, written atomically (temporary file in the same folder, then rename), so a
killed job never leaves a half-written result."""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np


def _atomic(path: str, write):
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_npz(path: str, **arrays):
    _atomic(path, lambda f: np.savez_compressed(f, **arrays))


def save_json(path: str, obj):
    _atomic(path, lambda f: f.write(json.dumps(obj, indent=2, default=_plain).encode()))


def _plain(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x)}")
