"""The tree is portable: a fresh clone on another machine holds nothing of the machine it was made on.

A tracked ``.venv`` symlink to a temporary folder once broke both README commands on every
machine but its maker's (``[Errno 17] File exists``). These tests read the tree as git tracks
it (``git ls-files``), not the working folder, and name what they find one line each.
The scripts' own check of an existing ``.venv`` (``scripts/venv-check``) is tested here too.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: An absolute path that names one machine's folders: a temporary folder's entry, a home folder's, root's,
#: this workplace's checkout, a macOS temporary or home folder, or a package cache under /opt. Bare ``/root``,
#: ``/home`` and ``/tmp`` (the folders as concepts, e.g. what systemd's ProtectHome hides) are not matched.
#: Not preceded by a word character, a dot, ``~``, ``$`` or a slash: ``example.org/home/x``, ``$PWD/tmp/x``
#: and ``~/tmp`` are not absolute paths of this machine.
MACHINE_PATH = re.compile(
    r"(?<![\w.~$/-])(/tmp/[\w.-]+|/home/[\w.-]+|/root/[\w.-]+|/work/[\w.-]*|/Users/[\w.-]+|"
    r"/var/folders/[\w.-]+|/private/var/[\w.-]+|/opt/[\w.-]+)")

#: Reviewed absolute paths a tracked file may name: the deployment's own venv in the operator's guide and the
#: systemd unit's notes (``/opt/qcar``, made from a system Python; docs/operator.md).
ALLOWED = ("/opt/qcar",)
#: Reviewed files that name machine paths on purpose: this test's own examples of what it finds.
ALLOWED_FILES = ("tests/test_portability.py",)


def tracked(root: Path = REPO) -> list[tuple[str, str]]:
    """(mode, path) of every file git tracks in ``root``."""
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.fail("the portability tests read the tree through git: run them in a git checkout with git installed")
    out = subprocess.run(["git", "ls-files", "-s", "-z"], cwd=root, capture_output=True, check=True).stdout
    rows = []
    for entry in out.decode().split("\0"):
        if entry:
            meta, path = entry.split("\t", 1)
            rows.append((meta.split()[0], path))
    return rows


def symlinks(rows: list[tuple[str, str]], root: Path = REPO) -> list[str]:
    """One line per tracked symlink, with the target git holds for it (the working tree may differ)."""
    return [f"{path}: a tracked symlink (to {link_target(root, path)})" for mode, path in rows if mode == "120000"]


def link_target(root: Path, path: str) -> str:
    return subprocess.run(["git", "cat-file", "-p", f":{path}"], cwd=root, capture_output=True, text=True).stdout


def machine_paths(rows: list[tuple[str, str]], root: Path = REPO) -> list[str]:
    found = []
    for mode, path in rows:
        f = root / path
        if mode == "120000" or not f.is_file() or path in ALLOWED_FILES:
            continue
        data = f.read_bytes()
        if b"\0" in data[:8192]:  # binary
            continue
        for n, line in enumerate(data.decode(errors="replace").splitlines(), 1):
            for m in MACHINE_PATH.finditer(line):
                if not m.group(1).startswith(ALLOWED):
                    found.append(f"{path}:{n}: names the machine path {m.group(1)}")
    return found


def test_no_tracked_symlink() -> None:
    found = symlinks(tracked())
    assert not found, "\n".join(found)


def test_no_tracked_file_names_a_path_of_the_machine_it_was_made_on() -> None:
    found = machine_paths(tracked())
    assert not found, "\n".join(found)


def test_the_checks_find_what_they_look_for(tmp_path: Path) -> None:
    """Each check on a tree that has the fault (the tree this issue was filed against had both kinds)."""
    assert MACHINE_PATH.search("link: /tmp/fv").group(1) == "/tmp/fv"  # type: ignore[union-attr]
    assert MACHINE_PATH.search("python /root/.pyenv/versions/3.11.7/bin/python")  # a home folder's entry
    assert MACHINE_PATH.search("cd /work/main && make")
    for fine in ("outside /root, /home and /tmp", "https://example.org/home/x", "$PWD/tmp/out", "~/tmp/x",
                 "/opt/qcar/bin/qcar-ctrl", "/etc/qcar/ctrl.toml", "/usr/bin/python3"):
        m = MACHINE_PATH.search(fine)
        assert m is None or m.group(1).startswith(ALLOWED), fine
    repo = tmp_path / "r"
    repo.mkdir()
    (repo / ".venv").symlink_to("/tmp/fv")
    (repo / "notes.txt").write_text("made in /tmp/pytest-of-root/x\n")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(repo)]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "-f", ".venv", "notes.txt"], check=True)
    rows = tracked(repo)
    assert symlinks(rows, repo) == [".venv: a tracked symlink (to /tmp/fv)"]
    assert machine_paths(rows, repo) == ["notes.txt:1: names the machine path /tmp/pytest-of-root"]


@pytest.mark.parametrize("kind", ["folder", "file", "symlink"])
def test_gitignore_ignores_a_venv_whatever_it_is(tmp_path: Path, kind: str) -> None:
    """``.venv`` is ignored as a folder, a file or a link (``.venv/`` matched folders only: a link slipped in)."""
    shutil.copy(REPO / ".gitignore", tmp_path / ".gitignore")
    subprocess.run(["git", "-C", str(tmp_path), "init", "-q"], check=True)
    v = tmp_path / ".venv"
    if kind == "folder":
        (v / "bin").mkdir(parents=True)
        (v / "bin" / "python").write_text("")
    elif kind == "file":
        v.write_text("")
    else:
        v.symlink_to(tmp_path / "elsewhere")
    status = subprocess.run(["git", "-C", str(tmp_path), "status", "--porcelain", "--untracked-files=all"],
                            capture_output=True, text=True, check=True).stdout
    assert ".venv" not in status, status


def check_venv(tmp_path: Path, venv: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", "-c", f'. "{REPO}/scripts/venv-check"; check_venv "$1"; echo fine', "_", str(venv)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=60)


def test_the_scripts_say_in_one_line_what_is_wrong_with_an_existing_venv(tmp_path: Path) -> None:
    cases = {}
    (tmp_path / "dangling").symlink_to(tmp_path / "gone")
    cases["dangling"] = "dangling symlink"
    (tmp_path / "afile").write_text("")
    cases["afile"] = "is a file"
    (tmp_path / "empty").mkdir()
    cases["empty"] = "not a working virtualenv"
    other = tmp_path / "other" / "bin"  # a venv whose interpreter is another Python's
    other.mkdir(parents=True)
    (other / "python").write_text("#!/bin/sh\necho 2.7\n")
    (other / "python").chmod(0o755)
    cases["other"] = "was made with Python 2.7"
    for name, says in cases.items():
        r = check_venv(tmp_path, tmp_path / name)
        assert r.returncode == 2 and "fine" not in r.stdout, (name, r)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and says in lines[0] and "remove it (rm" in lines[0], (name, r.stderr)
    assert check_venv(tmp_path, tmp_path / "absent").stdout.strip() == "fine"  # the caller makes it
    # the venv these tests run in (./scripts/test made it with python3) passes
    assert sys.prefix != sys.base_prefix, "run the tests in the venv ./scripts/test makes"
    assert check_venv(tmp_path, Path(sys.prefix)).stdout.strip() == "fine"


def test_ci_runs_the_readme_commands_as_written() -> None:
    """``.ci/run`` runs the README's two commands as a newcomer types them: no QCAR_VENV, each one's failure fatal."""
    readme = (REPO / "README.md").read_text()
    section = readme.split("## Two commands", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"^    (\./scripts/\w+)\s*$", section, flags=re.M)
    assert commands == ["./scripts/demo", "./scripts/test"], commands
    ci = (REPO / ".ci" / "run").read_text()
    assert "set -euo pipefail" in ci  # any failing command fails the run
    lines = [ln.strip() for ln in ci.splitlines() if not ln.lstrip().startswith("#")]
    for cmd in commands:
        assert f"env -u QCAR_VENV {cmd}" in lines, f".ci/run does not run {cmd} as written (a line of its own)"
    assert not any(re.search(r"\bQCAR_VENV=", ln) for ln in lines), ".ci/run sets QCAR_VENV"
    assert any(ln.startswith("git clone") for ln in lines), ".ci/run runs in a fresh clone of its own"
