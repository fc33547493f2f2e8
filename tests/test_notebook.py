"""The analysis notebook executes top to bottom on the shipped demo table."""

import os

import nbformat
from nbclient import NotebookClient

HERE = os.path.dirname(__file__)
NB = os.path.join(HERE, "..", "notebooks", "recovery_curves.ipynb")


def test_notebook_executes():
    nb = nbformat.read(NB, as_version=4)
    NotebookClient(
        nb,
        timeout=300,
        kernel_name="python3",
        resources={"metadata": {"path": os.path.dirname(NB)}},
    ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    # The comparison cell printed its verdict and the plots rendered as images.
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "is better than" in text
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 2
