"""File checks every CLI shares, so a bad path is one clear line before any long work starts.

:func:`writable_output` is called on an output path at start-up (a design that takes a
minute, a run that takes an hour must not fail at the end because the folder is
read-only); it creates and removes a probe file there, since ``os.access`` answers yes
to root almost everywhere. The writers still write atomically (temp file + rename).
:func:`read_text` reads an input file and turns every way it can be wrong into one
message that names the file; :func:`read_toml` does the same for the TOML files every
qcar tool reads (gains, vehicle, scenario, controller config).
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

#: Input files larger than this are refused unread (every qcar file is a few kB).
MAX_INPUT_BYTES = 16 * 1024 * 1024


class FileProblemError(ValueError):
    """A path cannot be used as asked (the message names the option or file and why)."""


def writable_output(path: str | Path, option: str) -> Path:
    """``path`` as a file that can be created or replaced: its folder exists and is writable.

    Raises
    ------
    FileProblemError
        Named after ``option`` (e.g. ``--stats-json``): the folder is missing, not a
        folder or not writable, or ``path`` is a directory.
    """
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise FileProblemError(f"{option}: {p} is a directory, not a file")
    if not parent.exists():
        raise FileProblemError(f"{option}: folder {parent} does not exist")
    if not parent.is_dir():
        raise FileProblemError(f"{option}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise FileProblemError(f"{option}: folder {parent} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise FileProblemError(f"{option}: {p} exists and is not writable")
    _probe(parent, option)
    return p


def _probe(folder: Path, option: str) -> None:
    """Create and remove a file in ``folder``: as root ``os.access`` says yes to almost anything (/proc, a read-only
    mount), so only a file that was really created shows the folder takes one (the writers' temp file goes there)."""
    probe = folder / f".qcar-probe-{os.getpid()}.tmp"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise FileProblemError(f"{option}: cannot create a file in {folder}: {exc.strerror}") from None
    os.close(fd)
    try:
        probe.unlink()
    except OSError:
        pass


def writable_folder(path: str | Path, option: str) -> Path:
    """``path`` as an output folder: it exists and is writable, or it can be made (it is made)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise FileProblemError(f"{option}: {p} exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FileProblemError(f"{option}: cannot create folder {p}: {exc.strerror}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise FileProblemError(f"{option}: folder {p} is not writable")
    _probe(p, option)
    return p


def read_text(path: str | Path, what: str = "file") -> str:
    """The text of an input file, or :class:`FileProblemError` naming the file: missing, a folder,
    unreadable, too large or not UTF-8 text."""
    p = Path(path)
    try:
        if p.is_dir():
            raise FileProblemError(f"{p}: is a directory, not a {what}")
        size = p.stat().st_size
        if size > MAX_INPUT_BYTES:
            raise FileProblemError(f"{p}: {size} bytes, larger than any {what} ({MAX_INPUT_BYTES} at most)")
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileProblemError(f"{p}: no such file") from None
    except PermissionError:
        raise FileProblemError(f"{p}: not readable (permission denied)") from None
    except UnicodeDecodeError:
        raise FileProblemError(f"{p}: not a text {what} (binary content)") from None
    except OSError as exc:
        raise FileProblemError(f"{p}: cannot read: {exc.strerror}") from None


def read_toml(path: str | Path, what: str = "file") -> dict[str, Any]:
    """The parsed TOML of an input file, or :class:`FileProblemError` naming the file (as :func:`read_text`,
    or "not valid TOML" with the parser's line and column)."""
    text = read_text(path, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FileProblemError(f"{path}: not valid TOML: {exc}") from None
