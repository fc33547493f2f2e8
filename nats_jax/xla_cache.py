"""Atomic writes for JAX's persistent compilation cache (`programs.use_compile_cache`).

JAX's file cache (jax._src.lru_cache.LRUCache, jax 0.4.30-0.10) writes an entry in
place and never rewrites one that exists. A write that fails part-way (a full disk, a
file-size limit, a kill) then leaves a truncated entry that every later run reads,
warns about ("incomplete or truncated stream") and compiles again, for good.
`install` makes each entry appear complete or not at all: JAX writes it under a
temporary key in the same folder and it is renamed into place; a rename also replaces
an entry that is there, so an entry left truncated by an older version heals with the
next compile of its program. Temporaries of killed writers are removed after an hour.
An entry that cannot be written (a full disk, a file-size limit) is one warning line
per folder, where JAX would print two for every program.

The folder holds executables that JAX loads and runs: it must be writable only by its
user (a warning says so otherwise).
"""

from __future__ import annotations

import os
import sys
import time

TMP = ".tmp-"
STALE_S = 3600.0  # a temporary this old has no live writer


def install(folder: str) -> bool:
    """Makes this process's compilation-cache writes atomic (once; True when installed,
    False where this JAX has no file cache of the known shape, which is then left as
    it is). Removes stale temporaries from `folder` and warns if others may write it."""
    try:
        from jax._src import lru_cache
    except ImportError:
        return False
    cls, suffix = getattr(lru_cache, "LRUCache", None), getattr(lru_cache, "_CACHE_SUFFIX", None)
    if cls is None or suffix is None or not callable(getattr(cls, "put", None)):
        return False
    _tidy(folder)
    if getattr(cls.put, "_nats_atomic", False):
        return True
    put = cls.put
    atime = getattr(lru_cache, "_ATIME_SUFFIX", None)

    def atomic_put(self, key: str, value: bytes) -> None:
        tmp = f"{TMP}{os.getpid()}-{time.monotonic_ns()}-{key}"
        names = [(f"{tmp}{suffix}", f"{key}{suffix}")]
        if atime:
            names.append((f"{tmp}{atime}", f"{key}{atime}"))
        try:
            put(self, tmp, value)  # JAX's own write (locking, eviction), under tmp
            for src, dst in names:
                src = os.path.join(str(self.path), src)
                if os.path.exists(src):
                    os.replace(src, os.path.join(str(self.path), dst))
        except OSError as e:  # JAX would warn in two lines per program
            _cannot_write(str(self.path), e)
        finally:
            for src, _ in names:
                src = os.path.join(str(self.path), src)
                if os.path.exists(src):
                    os.unlink(src)

    atomic_put._nats_atomic = True
    cls.put = atomic_put
    return True


_WARNED: set[str] = set()  # folders warned about by _cannot_write


def _cannot_write(folder: str, e: OSError):
    """One line, once per folder and process, for a cache entry that cannot be written
    (a full disk, a file-size limit): the program runs, and compiles again next time."""
    if folder in _WARNED:
        return
    _WARNED.add(folder)
    print(
        f"nats_jax: warning: cannot write the compilation cache {folder} "
        f"([Errno {e.errno}] {e.strerror}); programs compile again in the next run",
        file=sys.stderr,
    )


def _tidy(folder: str):
    """Deletes temporaries older than STALE_S in `folder`; warns once if the folder is
    writable by others (they could put executables there that this process would run)."""
    try:
        names = os.listdir(folder)
        mode = os.stat(folder).st_mode
    except OSError:
        return
    now = time.time()
    for name in names:
        if name.startswith(TMP):
            path = os.path.join(folder, name)
            try:
                if now - os.stat(path).st_mtime > STALE_S:
                    os.unlink(path)
            except OSError:
                pass
    if mode & 0o022:
        print(
            f"nats_jax: warning: the compilation cache {folder} is writable by others; "
            f"it holds programs this process runs (chmod go-w it)",
            file=sys.stderr,
        )
