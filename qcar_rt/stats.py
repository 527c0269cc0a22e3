"""Timing statistics in fixed memory and fixed cost: a log-bucket (HDR-style) histogram.

Every value goes into one of a fixed number of buckets: octaves of ``lowest`` (powers
of two), each split into :data:`SUB_BUCKETS` equal parts, so a bucket is at most
1/SUB_BUCKETS = 3.1 % of its value wide. :meth:`Histogram.add` is O(1) and allocates
nothing; :meth:`Histogram.percentile` is one cumulative sum over the fixed bucket array
(C speed) and a bisection, whatever the number of samples — never a sort. That is what
makes it safe beside a 1 kHz loop after hours of samples.
"""

from __future__ import annotations

import bisect
import itertools
import math
from typing import Any

#: Equal-width sub-buckets per octave (relative resolution 1/32 = 3.1 %).
SUB_BUCKETS = 32
#: Default smallest resolved value (s) and number of octaves above it: 100 ns ... 13.4 s.
DEFAULT_LOWEST = 1e-7
DEFAULT_OCTAVES = 27


class Histogram:
    """Counts of samples in log buckets, plus the exact count, sum, min and max.

    Values at or below ``lowest`` (zero and negative ones included) land in the first
    bucket, values above the top octave in the last; ``min``/``max`` stay exact, and a
    percentile is clipped to them. NaN is not counted as a sample (see ``nans``).

    Parameters
    ----------
    lowest : float
        Width scale of the first octave (s, or any unit).
    octaves : int
        Number of octaves; the largest resolved value is ``lowest * 2**octaves``.
    """

    __slots__ = ("_counts", "_lowest", "_n", "count", "max", "min", "nans", "total", "visits")

    def __init__(self, lowest: float = DEFAULT_LOWEST, octaves: int = DEFAULT_OCTAVES) -> None:
        if not (lowest > 0 and octaves >= 1):
            raise ValueError("Histogram needs lowest > 0 and octaves >= 1")
        self._lowest = lowest
        self._n = octaves * SUB_BUCKETS
        self._counts = [0] * self._n
        self.count = 0
        self.nans = 0
        self.total = 0.0  # the samples' sum (the mean without a second pass)
        self.min = math.inf
        self.max = -math.inf
        self.visits = 0  # buckets read by percentile queries (a cost counter for tests)

    @property
    def buckets(self) -> int:
        return self._n

    def _index(self, value: float) -> int:
        r = value / self._lowest
        if r <= 1.0:
            return 0
        m, e = math.frexp(r)  # r = m * 2**e, 0.5 <= m < 1: octave e - 1, position 2m - 1 within it
        i = (e - 1) * SUB_BUCKETS + int((2.0 * m - 1.0) * SUB_BUCKETS)
        return i if i < self._n else self._n - 1

    def _upper(self, i: int) -> float:
        octave, sub = divmod(i, SUB_BUCKETS)
        return self._lowest * 2.0 ** octave * (1.0 + (sub + 1) / SUB_BUCKETS)

    def add(self, value: float) -> None:
        """Count one sample: O(1), no allocation (safe in a real-time loop)."""
        if value != value:  # NaN
            self.nans += 1
            return
        self._counts[self._index(value)] += 1
        self.count += 1
        self.total += value
        if value > self.max:
            self.max = value
        if value < self.min:
            self.min = value

    def reset(self) -> None:
        """Forget every sample (one slice assignment: fixed cost)."""
        self._counts[:] = itertools.repeat(0, self._n)
        self.count = self.nans = 0
        self.total = 0.0
        self.min, self.max = math.inf, -math.inf

    def percentile(self, q: float) -> float:
        """Nearest-rank percentile (0..100), to the bucket's upper edge clipped to [min, max]; NaN if empty."""
        if self.count == 0:
            return math.nan
        rank = min(self.count, max(1, math.ceil(q / 100.0 * self.count)))
        cumulative = list(itertools.accumulate(self._counts))
        self.visits += self._n
        i = bisect.bisect_left(cumulative, rank)
        if i == self._n - 1:  # the overflow bucket: its only known edge is the exact max
            return self.max
        return min(max(self._upper(i), self.min), self.max)

    def summary(self, scale: float = 1.0) -> dict[str, float]:
        """p50/p99/max (scaled, e.g. 1e6 for microseconds) and the count."""
        if self.count == 0:
            return {"count": 0, "p50": math.nan, "p99": math.nan, "max": math.nan}
        return {"count": self.count, "p50": self.percentile(50) * scale, "p99": self.percentile(99) * scale,
                "max": self.max * scale}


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
