"""The size of a compiled program, by the part of nats_jax that wrote each kernel.

`python -m nats_jax.bench --compile` reads a compiled program's optimized HLO text
(`jax.stages.Compiled.as_text()`) with `profile(text)`. A *kernel* is one instruction
that XLA runs as a unit: an instruction of the entry computation, of a while loop's body
or condition or of a conditional's branch, other than the bookkeeping ones (parameters,
constants, tuples and their elements, bitcasts). A fusion is one kernel, whatever it
fuses. Each kernel is charged to the Python frames that traced it: XLA keeps a stack
of (file, function) frames per instruction (the `FileNames`, `FunctionNames`,
`FileLocations` and `StackFrames` tables, `stack_frame_id=` in the metadata); a fusion
without frames of its own takes those of the first instruction it fuses that has some.

- `module`: the innermost frame's file inside nats_jax (`policies/nats.py`, `sbl.py`,
  `metrics.py`, `sensing/pyramid.py`, ...): the code that wrote the operation.
- `phase`: the innermost frame in the loop (`simulate.py`, `loop.py`): the phase that
  called it (`Simulator.advance`, `Simulator._record`, `Simulator.choose`, ...; a nested
  function counts as the function it is defined in), so an SBL fit made for
  the metrics and one made for the policy's view are told apart.
"""

from __future__ import annotations

import collections
import re

SKIP = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all"}
LOOP_FILES = ("simulate.py", "loop.py")

_COMP = re.compile(r"^(?:ENTRY )?%(\S+) .*\{$")
_INSTR = re.compile(r"^\s+(?:ROOT )?%\S+ = .*? ([a-z][a-z0-9-]*)\(")
_FRAME = re.compile(r"stack_frame_id=(\d+)")
_CALLS = re.compile(r"(?:calls|to_apply)=%([\w.\-]+)")
_TABLE = re.compile(r"^(\d+) (.*)$")
_FIELD = re.compile(r"(\w+)=(\d+)")


def _tables(lines: list[str]) -> dict[str, dict[int, str]]:
    out: dict[str, dict[int, str]] = {}
    name = None
    for line in lines:
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            name = line
            out[name] = {}
        elif not line.strip():
            name = None
        elif name is not None and (m := _TABLE.match(line)):
            out[name][int(m.group(1))] = m.group(2)
    return out


def _frames(tables: dict[str, dict[int, str]]):
    """stack_frame_id -> [(file, function), ...], innermost first."""
    files = {i: s.strip('"') for i, s in tables.get("FileNames", {}).items()}
    funcs = {i: s.strip('"') for i, s in tables.get("FunctionNames", {}).items()}
    locs = {i: dict((k, int(v)) for k, v in _FIELD.findall(s)) for i, s in
            tables.get("FileLocations", {}).items()}  # fmt: skip
    frames = {i: dict((k, int(v)) for k, v in _FIELD.findall(s)) for i, s in
              tables.get("StackFrames", {}).items()}  # fmt: skip

    def chain(fid: int) -> list[tuple[str, str]]:
        out, seen = [], set()
        while fid in frames and fid not in seen:
            seen.add(fid)
            loc = locs.get(frames[fid].get("file_location_id", 0), {})
            out.append(
                (
                    files.get(loc.get("file_name_id"), "?"),
                    funcs.get(loc.get("function_name_id"), "?"),
                )
            )
            # The text prints a frame's parent as its id + 1 (0: none), so a root frame
            # reads as its own parent.
            fid = frames[fid].get("parent_frame_id", 0) - 1
        return out

    return chain


def _short(path: str) -> str | None:
    """A file's path inside the nats_jax package, or None for files outside it."""
    parts = path.replace("\\", "/").split("/")
    if "nats_jax" not in parts:
        return None
    return "/".join(parts[len(parts) - parts[::-1].index("nats_jax") :])


def profile(text: str) -> dict:
    """Kernels of an optimized HLO module's text: their count, and counts by `module` and by
    `phase` (see the module docstring); `other` where no frame in nats_jax traced it."""
    lines = text.splitlines()
    chain = _frames(_tables(lines))
    comps: dict[str, list[tuple[str, int | None, list[str]]]] = {}
    called: set[str] = set()
    cur = None
    for line in lines:
        if m := _COMP.match(line):
            cur = m.group(1)
            comps[cur] = []
        elif line.startswith("}"):
            cur = None
        elif cur is not None and (m := _INSTR.match(line)):
            f = _FRAME.search(line)
            calls = _CALLS.findall(line)
            if m.group(1) == "fusion" or " to_apply=" in line:
                called.update(calls)
            comps[cur].append((m.group(1), int(f.group(1)) if f else None, calls))

    def frame_of(op, fid, calls, depth=0):
        if fid is not None or depth > 4:
            return fid
        for c in calls:
            for op2, fid2, calls2 in comps.get(c, []):
                if (got := frame_of(op2, fid2, calls2, depth + 1)) is not None:
                    return got
        return None

    by_module: collections.Counter = collections.Counter()
    by_phase: collections.Counter = collections.Counter()
    kernels = 0
    for name, instrs in comps.items():
        if name in called:
            continue
        for op, fid, calls in instrs:
            if op in SKIP:
                continue
            kernels += 1
            frames = chain(fid) if (fid := frame_of(op, fid, calls)) is not None else []
            own = [(_short(f), fn) for f, fn in frames if _short(f) is not None]
            by_module[own[0][0] if own else "other"] += 1
            loop = [fn.split(".<locals>")[0] for f, fn in own if f in LOOP_FILES]
            by_phase[loop[0] if loop else "other"] += 1
    return {"kernels": kernels, "module": dict(by_module), "phase": dict(by_phase)}
