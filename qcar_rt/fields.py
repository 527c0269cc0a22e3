"""Typed, range-checked fields of a parsed file: the one validator every qcar file format uses.

The gains file, the vehicle file, scenarios, the controller config and the certificate
all read their tables through :class:`Fields`. Every problem is one line that names the
file and the dotted field (``paper.toml: design.rho: must be > 0, got -1``), raised as
the format's own error type, so a CLI prints it and exits 2 with nothing written.

Each format declares the range of every numeric field once, as a table of
:class:`Range` by dotted name (``SCENARIO_RANGES`` and the like). The reader enforces
it, and ``docs/file-ranges.md`` is generated from it (``tools/gen_file_ranges.py``), so
the documented range is the enforced one.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any


def _fmt(x: float) -> str:
    return str(int(x)) if x == int(x) and abs(x) < 1e12 else f"{x:g}"


@dataclass(frozen=True)
class Range:
    """The documented range of a numeric field: bounds (inclusive unless ``*_open``), unit, integer or not."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    integer: bool = False
    doc: str = ""

    def span(self) -> str:
        """The interval and unit, e.g. ``(0, 604800] s``."""
        lo = "-inf" if self.lo is None else _fmt(self.lo)
        hi = "inf" if self.hi is None else _fmt(self.hi)
        left = "(" if self.lo_open or self.lo is None else "["
        right = ")" if self.hi_open or self.hi is None else "]"
        return f"{left}{lo}, {hi}{right}" + (f" {self.unit}" if self.unit else "")

    def text(self) -> str:
        """E.g. ``(0, 604800] s`` or ``integer in [1, 1000]``."""
        return ("integer in " if self.integer else "") + self.span()

    def problem(self, v: float) -> str | None:
        """Why ``v`` (finite) is outside the range, or None."""
        if self.integer and v != int(v):
            return f"must be an integer, got {v!r}"
        bad = (self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo))) or \
              (self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi)))
        return f"must be {'an integer ' if self.integer else ''}in {self.span()}, got {v!r}" if bad else None


class FieldError(ValueError):
    """A field of a file is missing, of the wrong type or out of range (the default error type)."""


def _is_number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float))


class Fields:
    """One table of a parsed file (TOML or JSON), read field by field.

    Parameters
    ----------
    data : mapping
        The table.
    where : str
        Its dotted name in the file ("" for the top level), e.g. ``"design"``.
    src : str
        The file (path or name) the messages start with ("" when the caller adds it).
    error : type of ValueError
        What the checks raise (e.g. ``GainsFileError``).
    ranges : mapping of dotted name to Range, optional
        The format's documented ranges. When given, every number read must have one
        (a field without a documented range is a programming error, KeyError) and is
        held to it, besides any bounds the call adds.
    """

    def __init__(self, data: Mapping[str, Any], where: str, src: str, error: type[ValueError] = FieldError,
                 ranges: Mapping[str, Range] | None = None) -> None:
        self.data, self.where, self.src, self.error, self.ranges = data, where, src, error, ranges

    def _range(self, key: str, v: float) -> None:
        if self.ranges is None:
            return
        rng = self.ranges[self.name(key)]  # KeyError: a numeric field the format's table does not document
        problem = rng.problem(v)
        if problem:
            raise self.err(key, problem)

    def name(self, key: str) -> str:
        """The dotted name of ``key`` in the file."""
        return f"{self.where}.{key}" if self.where else key

    def err(self, key: str, msg: str) -> ValueError:
        return self.error(f"{self.src}: {self.name(key)}: {msg}" if self.src else f"{self.name(key)}: {msg}")

    def need(self, key: str) -> Any:
        """The raw value of ``key``; missing is an error."""
        if key not in self.data:
            raise self.err(key, "missing")
        return self.data[key]

    def num(self, key: str, default: float | None = None, *, lo: float | None = None, hi: float | None = None,
            positive: bool = False, below: float | None = None) -> float:
        """A finite number, optionally with a default and a range.

        ``lo`` / ``hi`` are inclusive bounds, ``positive`` means > 0 and ``below`` an
        exclusive upper bound.
        """
        if key not in self.data:
            if default is None:
                raise self.err(key, "missing")
            return default
        v = self.data[key]
        if not _is_number(v) or not math.isfinite(v):
            raise self.err(key, f"must be a finite number, got {v!r}")
        self._range(key, v)
        if positive and v <= 0:
            raise self.err(key, f"must be > 0, got {v!r}")
        if lo is not None and v < lo:
            raise self.err(key, f"must be >= {lo:g}, got {v!r}")
        if hi is not None and v > hi:
            raise self.err(key, f"must be <= {hi:g}, got {v!r}")
        if below is not None and v >= below:
            raise self.err(key, f"must be < {below:g}, got {v!r}")
        return float(v)

    def opt(self, key: str, **bounds: Any) -> float | None:
        """:meth:`num` if ``key`` is present, else None."""
        return self.num(key, **bounds) if key in self.data and self.data[key] is not None else None

    def str_(self, key: str, default: str | None = None, choices: Collection[str] | None = None) -> str:
        v = self.data.get(key, default)
        if not isinstance(v, str):
            raise self.err(key, "missing" if v is None else f"must be a string, got {v!r}")
        if choices and v not in choices:
            raise self.err(key, f"must be one of {', '.join(choices)}, got {v!r}")
        return v

    def flag(self, key: str, default: bool | None = None) -> bool:
        v = self.data.get(key, default)
        if not isinstance(v, bool):
            raise self.err(key, "missing" if v is None else f"must be true or false, got {v!r}")
        return v

    def nums(self, key: str, length: int | None = None) -> list[float]:
        """A non-empty list of finite numbers (of ``length`` if given)."""
        v = self.data.get(key)
        if not isinstance(v, list) or not v or (length is not None and len(v) != length):
            what = f"{length} numbers" if length is not None else "a non-empty list of numbers"
            raise self.err(key, f"must be {what}")
        for x in v:
            if not _is_number(x) or not math.isfinite(x):
                raise self.err(key, f"must be finite numbers, got {x!r}")
            self._range(key, x)
        return [float(x) for x in v]

    def typed(self, key: str, types: tuple[type, ...]) -> Any:
        """The value of ``key`` if it is one of ``types`` (a bool is not an int here) and finite if a float."""
        v = self.need(key)
        if (isinstance(v, bool) and bool not in types) or not isinstance(v, types):
            raise self.err(key, f"expected {' or '.join(t.__name__ for t in types)}, got {v!r}")
        if isinstance(v, float) and not math.isfinite(v):
            raise self.err(key, "must be finite")
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            self._range(key, float(v))
        return v

    def table(self, key: str) -> Fields:
        """The sub-table ``key`` (missing or not a table is an error)."""
        v = self.data.get(key)
        if not isinstance(v, Mapping):
            raise self.error(f"{self.src}: [{self.name(key)}]: missing table" if self.src
                             else f"[{self.name(key)}]: missing table")
        return Fields(v, self.name(key), self.src, self.error, self.ranges)

    def unknown(self, allowed: Collection[str]) -> None:
        """Refuse a field not in ``allowed`` (a typo must not be ignored)."""
        extra = sorted(set(self.data) - set(allowed))
        if extra:
            raise self.err(extra[0], f"unknown field (allowed: {', '.join(sorted(allowed))})")
