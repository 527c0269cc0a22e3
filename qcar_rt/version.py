"""The installed version of qcar, for every CLI's ``--version``."""

from __future__ import annotations

import argparse
from importlib import metadata


def version() -> str:
    """The version in the package metadata ("unknown" when qcar runs from a tree that was never installed)."""
    try:
        return metadata.version("qcar")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def add_version(parser: argparse.ArgumentParser) -> None:
    """``--version``: print ``PROG VERSION`` and exit 0."""
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")


def versions_text(modules: tuple[str, ...] = ("numpy", "can", "cantools", "matplotlib", "numba")) -> str:
    """qcar's, Python's and the named modules' versions, a line each (a module not installed says so)."""
    import importlib
    import sys

    lines = [f"qcar {version()}", f"python {sys.version.split()[0]}"]
    for name in modules:
        try:
            lines.append(f"{name} {getattr(importlib.import_module(name), '__version__', '?')}")
        except ImportError:
            lines.append(f"{name} (not installed)")
    return "\n".join(lines)
