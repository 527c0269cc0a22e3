"""Timing statistics in fixed memory: a ring of recent samples and running extremes."""

from __future__ import annotations

import math
from array import array
from typing import Any


class Samples:
    """Keeps the last ``capacity`` samples (for percentiles) and the all-time count and max."""

    def __init__(self, capacity: int = 65536) -> None:
        self._buf = array("d", bytes(8 * capacity))
        self._cap = capacity
        self._i = 0
        self.count = 0
        self.max = -math.inf

    def add(self, value: float) -> None:
        """O(1), no allocation: safe in a real-time loop."""
        self._buf[self._i] = value
        self._i = (self._i + 1) % self._cap
        self.count += 1
        if value > self.max:
            self.max = value

    def values(self) -> list[float]:
        n = min(self.count, self._cap)
        return sorted(self._buf[:n]) if self.count <= self._cap else sorted(self._buf)

    def percentile(self, q: float) -> float:
        """Nearest-rank percentile (0..100) of the retained samples; NaN if none."""
        return _rank(self.values(), q)

    def summary(self, scale: float = 1.0) -> dict[str, float]:
        """p50/p99/max (scaled, e.g. 1e6 for microseconds) and the count."""
        v = self.values()
        if not v:
            return {"count": 0, "p50": math.nan, "p99": math.nan, "max": math.nan}
        return {"count": self.count, "p50": _rank(v, 50) * scale, "p99": _rank(v, 99) * scale,
                "max": self.max * scale}


def _rank(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return math.nan
    n = len(sorted_values)
    return sorted_values[min(n - 1, max(0, math.ceil(q / 100.0 * n) - 1))]


def json_safe(obj: Any) -> Any:
    """A copy of ``obj`` (dicts, lists, numbers) with NaN/inf as None and numpy scalars as Python ones."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()  # numpy scalar
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj
