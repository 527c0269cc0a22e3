"""Help text from docstrings: a module's first paragraph as plain text for ``--help``.

The docstrings are reST (numpydoc): ``code``, :func:`name`, :mod:`name`. A terminal shows
those marks as they are, so every CLI takes its description through :func:`summary`.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:func|mod|class|meth|attr|data|obj|exc):`~?([^`]+)`")


def plain(text: str) -> str:
    """``text`` without reST inline markup: ``x`` and :role:`x` become x."""
    return _ROLE.sub(r"\1", text).replace("``", "")


def summary(doc: str | None) -> str:
    """The first paragraph of a docstring, as plain text."""
    return plain((doc or "").split("\n\n")[0]).strip()
