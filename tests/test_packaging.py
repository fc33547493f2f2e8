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
    """As PEP 639 has it: an SPDX expression and the licence file, no licence classifier
    (setuptools warns about a table and the classifier, and stops building such
    projects after 2027-02-18), a backend that reads the expression (setuptools 77)."""
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    project = pyproject["project"]
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert not [c for c in project["classifiers"] if c.startswith("License ::")]
    (backend,) = pyproject["build-system"]["requires"]
    assert re.fullmatch(r"setuptools>=(\d+)", backend) and int(backend.split(">=")[1]) >= 77


def test_ci_docs_build_fails_on_a_warning():
    """CI builds the site with --strict and without --quiet: with --quiet a warning no
    longer aborts a strict build (mkdocs 1.6), and CI passed on a broken reference."""
    (line,) = [ln for ln in (ROOT / ".ci" / "run").read_text().splitlines() if "mkdocs build" in ln]
    flags = line.split("mkdocs build", 1)[1].split()
    assert "--strict" in flags and not {"--quiet", "-q"} & set(flags)
    assert yaml.safe_load((ROOT / "mkdocs.yml").read_text())["strict"] is True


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
