"""Every repository path the README and docs/architecture.md name exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ("README.md", "docs/architecture.md")
TOP = {p.name for p in ROOT.iterdir()}
#: `a/b.py`, `a/`, `a.md`, `.ci/run` inside backticks (a code span may hold a command: every word is looked at)
PATHLIKE = re.compile(r"^\.?[A-Za-z_][\w.-]*(/[\w.@-]+)*/?$")
EXTENSIONS = (".py", ".md", ".toml", ".dbc", ".sh", ".service", ".json")


def _named_paths(text: str) -> set[str]:
    out = set()
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # fenced blocks are pictures, not references
    for span in re.findall(r"`([^`\n]+)`", text):
        for word in span.split():
            word = word.strip("(),;:")
            if not PATHLIKE.match(word) or word.split("/")[0] not in TOP:
                continue  # not a path of this repository (out/, /etc/..., a module name, a placeholder)
            if "/" in word or word.endswith(EXTENSIONS):
                out.add(word)
    return out


@pytest.mark.parametrize("doc", DOCS)
def test_every_path_a_doc_names_exists(doc: str) -> None:
    names = _named_paths((ROOT / doc).read_text())
    assert len(names) > 10, names  # the check reads something
    missing = sorted(n for n in names if not (ROOT / n).exists())
    assert not missing, f"{doc} names paths that do not exist: {missing}"


def test_no_file_of_the_project_points_outside_the_repository() -> None:
    hits = []
    for path in ROOT.rglob("*"):
        if path.suffix not in (*EXTENSIONS, ".service", "") or not path.is_file():
            continue
        if any(part.startswith(".") or part in ("out", "qcar.egg-info") for part in path.relative_to(ROOT).parts):
            continue
        try:
            text = path.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        if path.name != "test_docs.py" and ("DESIGN" + ".md" in text or "../" + "shared" in text):
            hits.append(str(path.relative_to(ROOT)))
    assert not hits, hits
