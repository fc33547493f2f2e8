"""The analysis notebook executes top to bottom on the shipped demo tables, and its
committed outputs are those of a fresh run (re-run `python notebooks/execute.py` after
changing the notebook or its data)."""

import base64
import io
import os
import sys

import matplotlib.image as mpimg
import nbformat
import numpy as np

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, "..", "notebooks"))
from execute import NOTEBOOKS, execute  # noqa: E402

NB = NOTEBOOKS[0]
STALE = "committed outputs are stale: run python notebooks/execute.py"


def _outputs(nb):
    return [c.get("outputs", []) for c in nb.cells if c.cell_type == "code"]


def _png(o):
    return mpimg.imread(io.BytesIO(base64.b64decode(o["data"]["image/png"])), format="png")


def test_notebook_executes_and_its_committed_outputs_are_fresh():
    committed = nbformat.read(NB, as_version=4)
    nb = execute(NB)
    outputs = [o for cell in _outputs(nb) for o in cell]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    # The comparison cells printed their verdicts and the plots rendered as images.
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "is better than" in text and "paired SE / unpaired SE" in text
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 3
    # Committed = fresh: text exactly; figures pixel by pixel up to antialiasing (mean
    # absolute difference below 1% of the range, same size).
    fresh_cells, old_cells = _outputs(nb), _outputs(committed)
    assert len(fresh_cells) == len(old_cells), STALE
    for fresh, old in zip(fresh_cells, old_cells):
        assert [o["output_type"] for o in fresh] == [o["output_type"] for o in old], STALE
        for f, o in zip(fresh, old):
            assert f.get("text") == o.get("text"), STALE
            fd, od = f.get("data", {}), o.get("data", {})
            assert sorted(fd) == sorted(od), STALE
            for kind in ("text/plain", "text/html"):
                if kind in fd and "image/png" not in fd:
                    assert fd[kind] == od[kind], STALE
            if "image/png" in fd:
                a, b = _png(f), _png(o)
                assert a.shape == b.shape and np.abs(a - b).mean() < 0.01, STALE
