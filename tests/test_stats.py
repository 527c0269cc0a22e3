"""The fixed-cost histogram: percentiles within a bucket of the exact ones, and a read cost independent of the count."""

from __future__ import annotations

import math
import random

import pytest

from qcar_rt.stats import SUB_BUCKETS, Histogram


def _exact(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100 * len(s)) - 1))]


@pytest.mark.parametrize("q", [1, 50, 90, 99, 99.9])
def test_percentile_within_one_bucket_of_the_sorted_value(q: float) -> None:
    rng = random.Random(1)
    values = [rng.lognormvariate(math.log(300e-6), 0.8) for _ in range(20_000)]
    h = Histogram()
    for v in values:
        h.add(v)
    exact = _exact(values, q)
    assert exact <= h.percentile(q) <= exact * (1 + 2.0 / SUB_BUCKETS)  # upper edge of the value's bucket


def test_extremes_nan_and_reset() -> None:
    h = Histogram()
    assert math.isnan(h.percentile(50)) and h.summary()["count"] == 0
    for v in (-1.0, 0.0, 5e-8, 100.0, math.nan):
        h.add(v)
    assert h.count == 4 and h.nans == 1
    assert h.min == -1.0 and h.max == 100.0 and h.percentile(100) == 100.0  # overflow bucket: the exact max
    assert h.percentile(1) <= 1.1e-7
    h.reset()
    assert h.count == 0 and math.isnan(h.percentile(99))


def test_a_percentile_read_costs_the_same_after_a_million_samples_as_after_a_thousand() -> None:
    rng = random.Random(2)
    small, big = Histogram(), Histogram()
    for _ in range(1_000):
        small.add(rng.expovariate(1 / 200e-6))
    for _ in range(1_000_000):
        big.add(rng.expovariate(1 / 200e-6))
    small.visits = big.visits = 0
    small.percentile(99)
    big.percentile(99)
    assert small.visits == big.visits == small.buckets  # one pass over the fixed bucket array, whatever the count
    assert big.count == 1_000_000
    assert abs(big.percentile(99) / small.percentile(99) - 1) < 0.35  # same distribution, same answer
