"""Where a real-time cycle's CPU goes: the loop thread's CPU time per stage, as fixed-cost histograms.

A loop that profiles (``qcar-ctrl --profile-cycle``) calls :meth:`CycleProfile.mark` at the
end of each stage with the stage's index (a stage may end several times a cycle: waits and
reads alternate); the time since the previous mark (the thread's own CPU clock,
``CLOCK_THREAD_CPUTIME_ID``: not wall time, so a preemption costs nothing here) adds to that
stage's share of the cycle, and :meth:`CycleProfile.end` puts each share in its histogram. The
marks of one cycle tile it: their sum is the cycle's CPU, the wait's wake-up included (on a VM
a timer wake-up alone is tens of µs of thread CPU).

A mark costs about 1 µs (one clock read and one histogram add); a loop that does not profile
holds ``None`` and pays one comparison per stage.
"""

from __future__ import annotations

import time
from typing import Any

from qcar_rt.stats import Histogram


class CycleProfile:
    """Thread CPU per named stage (µs summaries in :meth:`summary`).

    Parameters
    ----------
    stages : tuple of str
        The stages' names, in the order a cycle runs them; :meth:`mark` takes the index.
    """

    __slots__ = ("_acc", "_hist", "_t", "stages")

    def __init__(self, stages: tuple[str, ...]) -> None:
        self.stages = stages
        self._hist = [Histogram() for _ in stages]
        self._acc = [0] * len(stages)  # this cycle's ns per stage
        self._t = time.thread_time_ns()

    def mark(self, stage: int) -> None:
        """Stage ``stage`` has just ended (again): its CPU since the previous mark is counted to it."""
        t = time.thread_time_ns()
        self._acc[stage] += t - self._t
        self._t = t

    def end(self) -> None:
        """The cycle is over: each stage's CPU in it goes to its histogram (a stage it did not run: 0)."""
        acc = self._acc
        for i, h in enumerate(self._hist):
            h.add(acc[i] / 1e9)
            acc[i] = 0

    def summary(self) -> dict[str, Any]:
        """Per stage: count, p50, p99, max and mean (µs), and each stage's share of the mean cycle."""
        out: dict[str, Any] = {}
        total = 0.0
        for name, h in zip(self.stages, self._hist, strict=True):
            s = h.summary(1e6)
            s["mean"] = h.total / h.count * 1e6 if h.count else float("nan")
            total += s["mean"] if h.count else 0.0
            out[name] = s
        for s in out.values():
            s["share"] = s["mean"] / total if total > 0 and s["count"] else float("nan")
        return out
