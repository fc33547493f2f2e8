"""The results store: result files written atomically, what makes a result complete, and
the per-folder lock that keeps two processes from computing one cell twice.

`atomic` is the one writer of every file the package writes (results, figures, tables,
noise samples, the visibility cache): a temporary file in the target's folder renamed
into place, with the mode a plain `open` would give it (an existing file's mode, else
the umask applies). summary.json is written last and
is the commit marker: a folder holds a result once its summary.json exists, and that
result is complete only if every file it promises loads (`load_result`).
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import json
import os
import shutil
import tempfile

import numpy as np

SUMMARY, RESULTS, PICTURE, NOISE_PICTURE = (
    "summary.json",
    "results.npz",
    "recovery.png",
    "noise_fit.png",
)
TMP = ".tmp-"
LOCK = ".lock"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic(path: str, write):
    """Writes the file `path` through write(tmp), which writes it under a temporary name
    in the same folder (same extension, so writers that go by it still work); the file
    appears complete or not at all."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=TMP, suffix=os.path.basename(path))
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        # mkstemp makes it 0600; give it the mode open() would.
        mode = os.stat(path).st_mode & 0o7777 if os.path.exists(path) else 0o666 & ~_umask()
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_files(folder: str, write) -> list[str]:
    """Writes several files through write(tmp_folder) -> [paths written there], then
    renames each into `folder`; returns their final paths."""
    tmp = tempfile.mkdtemp(dir=folder, prefix=TMP)
    try:
        out = []
        for path in write(tmp):
            os.chmod(path, 0o666 & ~_umask())
            out.append(os.path.join(folder, os.path.basename(path)))
            os.replace(path, out[-1])
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def save_npz(path: str, **arrays):
    atomic(path, lambda tmp: np.savez_compressed(tmp, **arrays))


def save_json(path: str, obj):
    atomic_text(path, json.dumps(obj, indent=2, default=_plain))


DIGEST = "digest"  # summary.json's key: sha256 of results.npz and of the rest of the summary


def digest(folder: str, summary: dict) -> str:
    """The digest that binds a result's parts: sha256 over results.npz's bytes and the
    summary's canonical JSON (sorted keys) without the digest itself. A summary edited
    by hand, or a results.npz from another run, no longer matches."""
    h = hashlib.sha256()
    with open(os.path.join(folder, RESULTS), "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    rest = {k: v for k, v in summary.items() if k != DIGEST}
    h.update(json.dumps(json.loads(json.dumps(rest, default=_plain)), sort_keys=True).encode())
    return h.hexdigest()


def save_summary(folder: str, summary: dict):
    """summary.json (the commit marker, written last) with the digest of the result it
    completes (`digest`; results.npz must be written already)."""
    save_json(os.path.join(folder, SUMMARY), {**summary, DIGEST: digest(folder, summary)})


def check_digest(folder: str, summary: dict) -> str | None:
    """Why a result's parts are not trusted, or None: no recorded digest (a summary
    written before digests were recorded, or with them removed: `redigest` accepts
    such a result on purpose), or one that is not theirs."""
    want = summary.get(DIGEST)
    if not isinstance(want, str):
        return (
            f"{SUMMARY} has no digest of its {RESULTS} (written by an older version, or "
            f"edited); `python -m nats_jax.store --redigest FOLDER` accepts it on purpose"
        )
    try:
        got = digest(folder, summary)
    except OSError as e:
        return f"{RESULTS} is unreadable ({type(e).__name__}: {e})"
    if got != want:
        return (
            f"{SUMMARY} and {RESULTS} disagree with the digest recorded when they were "
            f"written (one was edited or replaced)"
        )
    return None


def redigest(folder: str) -> str:
    """Records the digest of a result written without one (by a version before digests,
    see `check_digest`), after checking that its files are otherwise complete
    (`load_result`); one line saying what was done. A result whose recorded digest is
    not its own is left as it is (IncompleteResult: recompute it instead)."""
    try:
        with open(os.path.join(folder, SUMMARY)) as f:
            summary = json.load(f)
    except (OSError, ValueError) as e:
        why = f"{SUMMARY} is unreadable ({type(e).__name__}: {e})"
        raise IncompleteResult(f"{folder}: {why}") from None
    if not isinstance(summary, dict):
        raise IncompleteResult(f"{folder}: {SUMMARY} is not a JSON object")
    if isinstance(summary.get(DIGEST), str):
        load_result(folder)  # its own digest, or IncompleteResult naming the disagreement
        return f"{folder}: has its digest already"
    load_result(folder, digests=False)
    save_summary(folder, {k: v for k, v in summary.items() if k != DIGEST})
    return f"{folder}: digest recorded"


def _plain(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x)}")


def remove_stale_temporaries(folder: str) -> int:
    """Deletes the temporary files and folders a killed job left in `folder`; returns
    how many. Call it only while holding the folder's lock: then no live writer owns one."""
    if not os.path.isdir(folder):
        return 0
    stale = [f for f in os.listdir(folder) if f.startswith(TMP)]
    for f in stale:
        path = os.path.join(folder, f)
        if os.path.isdir(path):
            shutil.rmtree(path)
        else:
            os.unlink(path)
    return len(stale)


def discard_result(folder: str):
    """Removes the result files of `folder`, the commit marker first (OSError where one
    is a folder: `unwritable` refuses such a folder before any work)."""
    for name in (SUMMARY, RESULTS, PICTURE, NOISE_PICTURE):
        path = os.path.join(folder, name)
        if os.path.lexists(path):
            os.unlink(path)


def unwritable(folder: str) -> str | None:
    """Why a result cannot be written into `folder` (one line: a file where the folder
    should be, a folder not writable, a result file's name taken by a folder), or None."""
    probe = os.path.abspath(folder)
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        return f"{probe} is a file, not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe} is not writable"
    for name in (SUMMARY, RESULTS, PICTURE, NOISE_PICTURE, LOCK):
        path = os.path.join(folder, name)
        if os.path.isdir(path) and not os.path.islink(path):
            return f"{path} is a folder, not a file (remove it)"
    return None


def atomic_text(path: str, text: str):
    def write(tmp):
        with open(tmp, "w") as f:
            f.write(text)

    atomic(path, write)


def provenance() -> dict:
    """Code and runtime identity of a result: package version, git revision of the source
    tree if it is a checkout (with `.dirty` for uncommitted changes), jax, device. Asked
    once per process (two git calls; a sweep asks for every cell)."""
    return dict(_provenance())


@functools.lru_cache(maxsize=1)
def _provenance() -> dict:
    import subprocess

    import jax

    from nats_jax import __version__

    here = os.path.dirname(os.path.abspath(__file__))
    rev = dirty = None
    try:
        rev = (
            subprocess.run(
                ["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
            ).stdout.strip()
            or None
        )
        if rev:
            dirty = bool(
                subprocess.run(
                    ["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
                    capture_output=True,
                    text=True,
                    timeout=10,
                    # read only: no index refresh, whose lock a killed git would leave
                    # (a file-size limit kills it with SIGXFSZ mid-write)
                    env=dict(os.environ, GIT_OPTIONAL_LOCKS="0"),
                ).stdout.strip()
            )
    except (OSError, subprocess.SubprocessError):
        pass
    code = __version__ + (f"+g{rev[:10]}" + (".dirty" if dirty else "") if rev else "")
    return {
        "code": code,
        "package": __version__,
        "git_rev": rev,
        "git_dirty": dirty,
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
    }


# Config keys that change reporting only: a result stays valid when they differ.
REPORT_ONLY = (
    "progress", "report_T", "thresholds", "aggregate", "resume", "render", "figure", "objective",
)  # fmt: skip


def result_identity(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in REPORT_ONLY}


class IncompleteResult(ValueError):
    """A folder whose result is partial or unreadable; str() is one line naming it."""


def load_result(folder: str, digests: bool = True) -> dict:
    """The summary of the result in `folder` after checking that every file it promises
    is there and loads: summary.json parses, results.npz holds every array with the
    shape of the summary's cell, the digest binds them (`check_digest`; not checked
    with digests=False, for `redigest`), the picture (and the noise-fit picture of
    fitted noise) exists. Raises IncompleteResult otherwise."""

    def bad(why):
        return IncompleteResult(f"{folder}: {why}")

    try:
        with open(os.path.join(folder, SUMMARY)) as f:
            summary = json.load(f)
        cell = summary["cell"]
        trials, T, J = int(cell["trials"]), int(cell["T"]), int(cell["J"])
    except FileNotFoundError:
        why = f"partial result: no {SUMMARY} (killed while writing, or being written)"
        raise bad(why) from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise bad(f"{SUMMARY} is unreadable ({type(e).__name__}: {e})") from None
    shapes = {
        "full_recovery": (trials, T),
        "partial_recovery": (trials, T),
        "found": (trials, T),
        "agent": (trials, T),
        "action": (trials, T),
        "time": (trials, T),
        "travel": (trials, T, J),
        "full_mean": (T,),
        "full_se": (T,),
        "partial_mean": (T,),
        "partial_se": (T,),
    }
    try:
        with np.load(os.path.join(folder, RESULTS), allow_pickle=False) as r:
            for name, shape in shapes.items():
                if name not in r.files:
                    raise bad(f"{RESULTS} lacks the array {name!r}")
                if r[name].shape != shape:
                    raise bad(f"{RESULTS}: {name} has shape {r[name].shape}, expected {shape}")
    except IncompleteResult:
        raise
    except Exception as e:  # zip, zlib, pickle and OS errors alike: the file is bad
        raise bad(f"{RESULTS} is unreadable ({type(e).__name__}: {e})") from None
    why = check_digest(folder, summary) if digests else None
    if why is not None:
        raise bad(why)
    pictures = summary.get("pictures")  # the pictures drawn (config key `figure`)
    if pictures is None:  # a result from before `figure`: it drew them all
        pictures = [PICTURE] + (
            [NOISE_PICTURE] if (summary.get("config", {}).get("noise") or {}).get("samples") else []
        )
    for name in pictures:
        if not os.path.isfile(os.path.join(folder, name)):
            raise bad(f"partial result: no {name}")
    return summary


def _differences(old, new, prefix: str = "") -> list[tuple[str, object, object]]:
    """(dotted key, old value, new value) where two nested config dicts differ."""
    out = []
    for k in sorted(set(old) | set(new), key=str):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append((f"{prefix}{k}", a, b))
    return out


def other_result(out_dir: str, config: dict) -> str | None:
    """A one-line description of a complete result of a different config in out_dir (a
    rerun would replace it: refused unless resume=false), else None. A partial result,
    or the same config's (skipped, or recomputed for another code version), is None."""
    try:
        summary = load_result(out_dir)
    except IncompleteResult:
        return None
    old = summary.get("config", {})
    diff = _differences(
        result_identity(old if isinstance(old, dict) else {}), result_identity(config)
    )
    if not diff:
        return None
    shown = ", ".join(f"{k}={a!r} there, {b!r} here" for k, a, b in diff[:3])
    more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
    return (
        f"holds a complete result of another config ({shown}{more}); not replaced: "
        f"resume=false replaces it, or choose another folder"
    )


def complete_result(out_dir: str, config: dict) -> dict | None:
    """The summary of a complete earlier result in out_dir (see `load_result`) for the
    same config and code version, else None."""
    try:
        summary = load_result(out_dir)
    except IncompleteResult:
        return None
    same_cfg = result_identity(summary.get("config", {})) == result_identity(config)
    same_code = summary.get("provenance", {}).get("code") == provenance()["code"]
    return summary if same_cfg and same_code else None


# Per-folder locks: an flock on `<folder>/.lock`. The kernel drops it when its process
# dies, however it dies, so a lock is never stale; the file itself stays. Locks held by
# this process are counted, so the launcher and the job it runs can both take one.
_HELD: dict[str, list] = {}  # folder -> [fd, count]


def lock(folder: str, wait: bool = True) -> bool:
    """Takes the lock of `folder` (created if needed): True once held; with wait=False,
    False at once if another process holds it."""
    folder = os.path.abspath(folder)
    if folder in _HELD:
        _HELD[folder][1] += 1
        return True
    os.makedirs(folder, exist_ok=True)
    fd = os.open(os.path.join(folder, LOCK), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except BlockingIOError:
        os.close(fd)
        return False
    _HELD[folder] = [fd, 1]
    return True


def unlock(folder: str):
    """Releases one `lock` of `folder` taken by this process (the flock with the last)."""
    held = _HELD.get(os.path.abspath(folder))
    if held is None:
        return
    held[1] -= 1
    if held[1] == 0:
        del _HELD[os.path.abspath(folder)]
        os.close(held[0])


def main(argv: list[str] | None = None):
    """`python -m nats_jax.store --redigest DIR [DIR ...]`: accepts on purpose the results
    under DIR written without digests (`redigest`), one line per result folder; exit 1
    if any could not be accepted (its line says why)."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m nats_jax.store", description=main.__doc__)
    ap.add_argument("--redigest", nargs="+", metavar="DIR", required=True)
    args = ap.parse_args(argv)
    failed = 0
    for top in args.redigest:
        if not os.path.isdir(top):
            ap.error(f"no such folder: {top}")
        for root, subdirs, files in os.walk(top):
            subdirs[:] = sorted(d for d in subdirs if d != ".hydra" and not d.startswith(TMP))
            if SUMMARY not in files:
                continue
            try:
                print(redigest(root))
            except IncompleteResult as e:
                print(f"not accepted: {e}", file=sys.stderr)
                failed += 1
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
