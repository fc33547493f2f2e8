"""Executes the notebooks in place, keeping their outputs (figures visible where the
repository is browsed); tests/test_notebook.py fails when the committed outputs differ
from a fresh run's. After changing a notebook or its data:

    python notebooks/execute.py
"""

from __future__ import annotations

import os
import sys

import nbformat
from nbclient import NotebookClient

HERE = os.path.dirname(os.path.abspath(__file__))
NOTEBOOKS = [os.path.join(HERE, "recovery_curves.ipynb")]


def execute(path: str):
    """The notebook at `path`, executed top to bottom in its folder (not written)."""
    nb = nbformat.read(path, as_version=4)
    NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": HERE}}
    ).execute()
    return nb


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "Agg")
    for path in sys.argv[1:] or NOTEBOOKS:
        nbformat.write(execute(path), path)
        print(f"executed {path}")
