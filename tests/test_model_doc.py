"""docs/model.md is the model the code cites: every "model §N" in the code, the
configs, the tests, the docs and the README names one of its section headings
("## N. Title"), and no citation of a design document outside the repository is left."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "docs" / "model.md"
CITE = re.compile(r"model\s+§(\d+)")
# "§N" ranges inside one citation ("model §2-4", "model §3, §4") cite every number.
RANGE = re.compile(r"model\s+§(\d+)\s*-\s*§?(\d+)")


def tracked_text_files():
    """The repository's tracked text files (git ls-files; binary files skipped)."""
    out = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.decode()
    for name in filter(None, out.split("\0")):
        path = ROOT / name
        if path.suffix in {".png", ".pdf", ".gif", ".npz", ".npy", ".csv"} or not path.is_file():
            continue
        try:
            yield name, path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue


def sections():
    return {int(n) for n in re.findall(r"^## (\d+)\. \S", MODEL.read_text(), re.M)}


def test_model_has_sections_1_to_16_in_order():
    numbers = [int(n) for n in re.findall(r"^## (\d+)\. \S", MODEL.read_text(), re.M)]
    assert numbers == list(range(1, 17))


def test_every_cited_section_exists():
    have = sections()
    missing = []
    for name, text in tracked_text_files():
        cited = {int(n) for n in CITE.findall(text)}
        for lo, hi in RANGE.findall(text):
            cited |= set(range(int(lo), int(hi) + 1))
        missing += [f"{name}: model §{n}" for n in sorted(cited - have)]
    assert not missing, missing


def test_citations_are_found_where_expected():
    # The scan must see the code's citations (a broken file walk would pass vacuously).
    counts = {}
    for name, text in tracked_text_files():
        top = name.split("/")[0]
        counts[top] = counts.get(top, 0) + len(CITE.findall(text))
    for top in ("nats_jax", "conf", "tests", "docs", "README.md"):
        assert counts.get(top, 0) > 0, (top, counts)


def test_no_design_document_cited():
    left = [
        f"{name}:{i}: {line.strip()}"
        for name, text in tracked_text_files()
        if name != "tests/test_model_doc.py"
        for i, line in enumerate(text.splitlines(), 1)
        if re.search(r"\bDESIGN", line)
    ]
    assert not left, left
