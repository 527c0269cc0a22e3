"""Every repository path the README and the docs name exists; every option they give a qcar command, it takes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ("README.md", "docs/architecture.md", "docs/user-guide.md", "docs/operator.md", "docs/contract.md",
        "docs/design-notes.md", "docs/full-vehicle.md")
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
    assert len(names) > (10 if doc in ("README.md", "docs/architecture.md", "docs/user-guide.md") else 1), names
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


#: qcar's commands as the docs name them, and how to ask each for its help (a subcommand's options are the
#: subcommand's plus the command's).
COMMANDS = {"qcar-ctrl": ["controller.cli"], "qcar-replay": ["controller.replay"], "qcar-report": ["hil.report"],
            "qcar-bench": ["hil.cli"], "qcar-record": ["telemetry.recorder"], "qcar-mon": ["monitor.cli"],
            "qcar-plant": ["plant_emulator.cli"], "qcar-synth": ["synth.cli"]}
SUBCOMMANDS = {"qcar-plant": ("run", "offline", "table", "replay", "scenarios", "figures"),
               "qcar-synth": ("design", "verify", "sweep", "report", "analyse")}


def _help(module: str, *sub: str) -> str:
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", module, *sub, "--help"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, (module, sub, r.stderr)
    return r.stdout


def _options_named(text: str) -> set[tuple[str, str, str]]:
    """(command, subcommand or "", --option) for every option a doc writes after a qcar command on one line."""
    out = set()
    for line in text.splitlines():
        line = line.split("  # ")[0].split("     # ")[0]  # a shell comment after a command names other things
        for m in re.finditer(r"\b(qcar-[a-z]+)((?:\s+[^\s`|;]+)*)", line):
            cmd, rest = m.group(1), m.group(2).split()
            if cmd not in COMMANDS:
                continue
            sub = rest[0] if rest and rest[0] in SUBCOMMANDS.get(cmd, ()) else ""
            for word in rest:
                opt = re.match(r"\[?(--[a-z][a-z0-9-]*)", word)
                if opt:
                    out.add((cmd, sub, opt.group(1)))
    return out


@pytest.mark.slow
def test_every_option_the_docs_give_a_qcar_command_is_one_it_takes() -> None:
    named: set[tuple[str, str, str]] = set()
    for doc in DOCS:
        named |= _options_named((ROOT / doc).read_text())
    assert len(named) > 40, sorted(named)  # the check reads something
    helps: dict[tuple[str, str], str] = {}
    missing = []
    for cmd, sub, opt in sorted(named):
        key = (cmd, sub)
        if key not in helps:
            helps[key] = _help(*COMMANDS[cmd], *([sub] if sub else [])) + (
                "".join(_help(*COMMANDS[cmd], s) for s in SUBCOMMANDS.get(cmd, ())) if not sub else
                _help(*COMMANDS[cmd]))
        if opt not in helps[key]:
            missing.append(f"{cmd} {sub} {opt}".replace("  ", " "))
    assert not missing, f"the docs name options the commands do not take: {missing}"
