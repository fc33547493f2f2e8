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


def remove_stale_temporaries(folder: str) -> int:
    """Deletes `.tmp-*` files a killed job left in its own folder; returns how many."""
    if not os.path.isdir(folder):
        return 0
    stale = [f for f in os.listdir(folder) if f.startswith(".tmp-")]
    for f in stale:
        os.unlink(os.path.join(folder, f))
    return len(stale)


def atomic_text(path: str, text: str):
    _atomic(path, lambda f: f.write(text.encode()))


def provenance() -> dict:
    """Code and runtime identity of a result: package version, git revision of the source
    tree if it is a checkout (with `.dirty` for uncommitted changes), jax, device."""
    import subprocess

    import jax

    from nats_jax import __version__

    here = os.path.dirname(os.path.abspath(__file__))
    rev = dirty = None
    try:
        rev = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip() or None
        if rev:
            dirty = bool(subprocess.run(["git", "-C", here, "status", "--porcelain",
                                         "--untracked-files=no"], capture_output=True, text=True,
                                        timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    code = __version__ + (f"+g{rev[:10]}" + (".dirty" if dirty else "") if rev else "")
    return {"code": code, "package": __version__, "git_rev": rev, "git_dirty": dirty,
            "jax": jax.__version__, "device": str(jax.devices()[0])}


# Config keys that change reporting only: a result stays valid when they differ.
REPORT_ONLY = ("progress", "report_T", "thresholds", "aggregate", "resume", "render")


def result_identity(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in REPORT_ONLY}


def complete_result(out_dir: str, config: dict) -> dict | None:
    """The summary of a complete earlier result in out_dir for the same config and code
    version, else None. Complete means both files exist; each was renamed into place
    whole, and summary.json is written last."""
    spath, rpath = os.path.join(out_dir, "summary.json"), os.path.join(out_dir, "results.npz")
    if not (os.path.exists(spath) and os.path.exists(rpath)):
        return None
    try:
        with open(spath) as f:
            summary = json.load(f)
    except (OSError, ValueError):
        return None
    same_cfg = result_identity(summary.get("config", {})) == result_identity(config)
    same_code = summary.get("provenance", {}).get("code") == provenance()["code"]
    return summary if same_cfg and same_code else None
