"""Packaging: one version number, a licence, a citation file and a changelog."""

import importlib.metadata
import re
import tomllib
from pathlib import Path

import yaml

import nats_jax

ROOT = Path(__file__).resolve().parents[1]


def test_version_single_sourced():
    assert importlib.metadata.version("nats_jax") == nats_jax.__version__
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    init = (ROOT / "nats_jax" / "__init__.py").read_text()
    assert len(re.findall(r"^__version__ = ", init, re.M)) == 1
    assert "version" not in yaml.safe_load((ROOT / "CITATION.cff").read_text())


def test_licence_named_in_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == {"text": "MIT"}
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert "License :: OSI Approved :: MIT License" in project["classifiers"]


def test_citation_names_the_paper():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    (paper,) = cff["references"]
    assert paper["title"] == "Multi-Agent Active Search using Realistic Depth-Aware Noise Model"
    assert paper["year"] == 2021


def test_changelog_has_this_version_first():
    heads = re.findall(r"^## \[?([^\]\s]+)\]?", (ROOT / "CHANGELOG.md").read_text(), re.M)
    released = [h for h in heads if h.lower() != "unreleased"]
    assert released and released[0] == nats_jax.__version__
