"""A timing limit judged beside the stall witness: a test's wall-clock bound that the host itself can break.

    with stall_witness(tmp_path) as w:
        t0 = time.monotonic(); ...; took = time.monotonic() - t0
    assert took < LIMIT or w.explains(t0, t0 + took, took - LIMIT), ...

The witness (:mod:`qcar_rt.witness`, SCHED_FIFO 90, one process per CPU) lists every stretch of
at least ``threshold_us`` in which a CPU could not run it. A measured time over its limit is the
host's when the witnessed stall time inside the measured interval (merged over the CPUs, from 1 ms
before it) is at least the excess: without those stalls the limit would have held. Anything else
over the limit fails the test, as a bug would.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.run import start_witness, stop_witness
from hil.verdict import merge_intervals


@dataclass
class Witnessed:
    """What the witness saw over a ``with stall_witness(...)`` block (filled when the block ends)."""

    data: dict[str, Any] = field(default_factory=dict)

    @property
    def stalls(self) -> list[tuple[float, float]]:
        return merge_intervals([(a, b) for _, a, b in self.data.get("stalls", [])])

    def stall_s(self, a: float, b: float) -> float:
        """Witnessed stall time (any CPU, merged) inside [a - 1 ms, b], monotonic seconds."""
        lo = a - 0.001
        return sum(max(0.0, min(b, e) - max(lo, s)) for s, e in self.stalls if e > lo and s < b)

    def explains(self, a: float, b: float, excess_s: float) -> bool:
        """Whether the host's stalls inside [a, b] account for ``excess_s`` over a limit."""
        return excess_s <= 0.0 or self.stall_s(a, b) >= excess_s


@contextmanager
def stall_witness(tmp: Path, threshold_us: float = 1000.0) -> Iterator[Witnessed]:
    """The stall witness on every CPU for the block; its stalls in the yielded :class:`Witnessed` afterwards."""
    out = tmp / "timing-witness.json"
    wit = start_witness(out, sorted(os.sched_getaffinity(0)), threshold_us=threshold_us)
    w = Witnessed()
    try:
        yield w
    finally:
        w.data = stop_witness(wit, out)
