"""tests/witnessed.py: a time over its limit is the host's only when witnessed stalls inside it cover the excess."""

from __future__ import annotations

import pytest
from witnessed import Witnessed


def test_only_stalls_inside_the_interval_excuse_the_excess() -> None:
    w = Witnessed({"stalls": [[0, 10.000, 10.030], [1, 10.020, 10.050], [0, 11.0, 11.5]]})
    assert w.stalls == [(10.0, 10.05), (11.0, 11.5)]  # merged over the CPUs
    assert w.stall_s(10.0, 10.2) == pytest.approx(0.05)
    assert w.explains(10.0, 10.2, 0.0499) and not w.explains(10.0, 10.2, 0.051)
    assert w.stall_s(10.06, 10.9) == 0.0 and not w.explains(10.06, 10.9, 0.001)  # stalls elsewhere excuse nothing
    assert w.explains(10.06, 10.9, 0.0)  # within the limit: nothing to excuse
    assert Witnessed({}).stall_s(0.0, 100.0) == 0.0
