"""mkdocs hooks (mkdocs.yml `hooks:`): the README is the site's home page and
CHANGELOG.md its changelog page, both kept at the repository root where GitHub and
PyPI show them. Their links into docs/ are rewritten to the site's pages; links to
other repository files become plain code spans (the site holds only docs/)."""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\[([^\]]+)\]\(([^)#\s]+)(#[^)\s]*)?\)")


def _rewrite(text: str) -> str:
    def one(m):
        label, target, anchor = m.group(1), m.group(2), m.group(3) or ""
        if re.match(r"[a-z]+://", target):
            return m.group(0)
        if target.startswith("docs/"):
            return f"[{label}]({target[len('docs/') :]}{anchor})"
        return label if label.startswith("`") else f"`{label}`"

    return LINK.sub(one, text)


def on_files(files, config):
    for name, source in (("index.md", "README.md"), ("changelog.md", "CHANGELOG.md")):
        text = _rewrite((ROOT / source).read_text(encoding="utf-8"))
        files.append(File.generated(config, name, content=text))
    return files
