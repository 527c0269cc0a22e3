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
