"""The user docs and docstrings say what is true now: no page, docstring or comment
names an issue, a round or session of work, a branch or a commit it was measured
against (CHANGELOG.md is where history goes). The patterns are precise on purpose: each
is a phrase that only a history narrative uses."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HISTORY = re.compile(
    r"\bissues? ?#?\d+"  # "issue 18", "issue #9", "issues 5"
    r"|\bissue\d+\b"  # a branch name "issue18"
    r"|\bs\d+-\d+\b"  # a branch name "s8-20"
    r"|\bsession \d+"
    r"|\b(?:first|second|third) round\b"
    r"|\bthe issue's\b"
    r"|\bother engineers\b"
    r"|\bmoved from the README\b"
    r"|\bthis branch\b"
    r"|\b(?:main|base) \(?[0-9a-f]{7,40}\b",  # "main f75155b": a commit measured against
    re.I,
)
PLACES = ("README.md", "docs", "nats_jax", "hydra_plugins", "conf", "tests", "examples", "sweeps")
SUFFIXES = {".md", ".py", ".yaml", ".sh"}


def files():
    out = subprocess.run(
        ["git", "ls-files", "-z", *PLACES], cwd=ROOT, capture_output=True, check=True
    ).stdout.decode()
    for name in filter(None, out.split("\0")):
        path = ROOT / name
        if path.suffix in SUFFIXES and path.is_file() and name != "tests/test_docs_history.py":
            yield name, path.read_text(encoding="utf-8")


def test_no_history_in_docs_and_docstrings():
    found = [
        f"{name}:{i}: {m.group(0)!r} in {line.strip()[:90]}"
        for name, text in files()
        for i, line in enumerate(text.splitlines(), 1)
        for m in [HISTORY.search(line)]
        if m
    ]
    assert not found, "\n".join(found)


def test_the_patterns_catch_history():
    for text in (
        "Moved from the README (issue 18)",
        "before: main f75155b",
        "branch s8-20",
        "### Issue 20, session 9",
        "Second round (the issue's remaining items)",
        "shared with other engineers' jobs",
    ):
        assert HISTORY.search(text), text
    for text in ("the round's data", "sync round", "trials=2048", "a session of measurements"):
        assert not HISTORY.search(text), text
