"""What held a real-time loop when its output stopped: a gap probe read once a cycle.

A FORCE_CMD gap on the bus that no witnessed stall explains is the controller's own: the
loop thread was computing (its work, a page fault, a garbage collection), or it was off
its CPU while the CPU was free for it (waiting for the GIL or a lock that another thread
of the process held, or preempted by a task of higher priority). The kernel counts each
of those per thread, so one ``getrusage(RUSAGE_THREAD)`` and one thread CPU clock read a
cycle (about 1 µs here together) tell them apart after the fact:

* ``cpu_ms``: CPU time the loop thread used between the two sends (``CLOCK_THREAD_CPUTIME_ID``, exact;
  ``getrusage``'s user and system times are split by ticks and were off by 3 ms in 50 here);
* ``minflt`` / ``majflt``: page faults it took meanwhile (with ``mlockall`` there should be none);
* ``nvcsw``: voluntary context switches (a cycle's sleep is one; more are waits: the GIL, a lock);
* ``nivcsw``: involuntary ones (preempted by a task of higher priority);
* ``gc``: garbage collections that ran meanwhile, in any thread (``gc.callbacks``: free until one runs);
* ``wake_late_ms``: how late the cycle that ended the gap woke after its deadline (past its
  sleep, the GIL included, since the clock is read with the GIL held).

:meth:`GapProbe.cause` reads them as one phrase. The monotonic times come from the caller
(``mark``), as it measured them; the probe reads only the thread's own counters.
"""

from __future__ import annotations

import gc
import resource
import time
from typing import Any, NamedTuple

from qcar_rt.stats import Histogram

#: Gaps kept in full (the count goes on beyond): fixed memory over hours.
GAPS_KEPT = 200


class Gap(NamedTuple):
    t: float  # time of the send before the gap (s, the caller's monotonic line)
    gap_ms: float  # from that send to the next
    wake_late_ms: float  # the gap's last cycle: its wake-up after its deadline
    work_ms: float  # the gap's last cycle: wake-up to send
    cpu_ms: float  # CPU time of the loop thread over the gap
    minflt: int
    majflt: int
    nvcsw: int
    nivcsw: int
    gc: int  # collections that started during the gap (any thread)

    def cause(self) -> str:
        """The likeliest holder of the loop over this gap, from the thread's own counters."""
        if self.gc:
            return f"a garbage collection ({self.gc}) ran"
        if self.majflt:
            return f"{self.majflt} major page fault(s) (a page read from disk: is mlockall on?)"
        if self.cpu_ms >= 0.5 * self.gap_ms:
            return (f"the loop thread computed {self.cpu_ms:.1f} ms of it"
                    + (f" ({self.minflt} minor page faults)" if self.minflt else "")
                    + " (or its vCPU was stolen while it ran: see the witness)")
        if self.nvcsw > 2 and self.nvcsw > self.nivcsw:
            return (f"the loop thread waited {self.nvcsw} times (the GIL or a lock another thread held) and "
                    f"ran {self.cpu_ms:.1f} ms")
        if self.nivcsw:
            return (f"the loop thread was preempted {self.nivcsw} times (a task of higher priority, or the host) "
                    f"and ran {self.cpu_ms:.1f} ms")
        return (f"the loop thread was off its CPU (ran {self.cpu_ms:.1f} ms): the host stole it (see the witness), or "
                f"a task of its priority or above kept it")


class GapProbe:
    """Records every gap between a loop's consecutive outputs longer than ``limit_s``, with what held it.

    Call :meth:`mark` once a cycle, right after the output went out. :meth:`close` unhooks it.
    """

    def __init__(self, limit_s: float) -> None:
        self.limit_ns = round(limit_s * 1e9)
        self.count = 0  # gaps seen (events keeps the first GAPS_KEPT)
        self.events: list[Gap] = []
        self.collections = 0  # garbage collections seen (all threads)
        self._last_ns: int | None = None
        self._ru: Any = None
        self._cpu_ns = 0
        self._gc_at_last = 0
        #: CPU time of the loop thread from one output to the next: one cycle's whole cost to its thread
        self.cycle_cpu = Histogram()
        self._cpu_first_ns = 0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self.collections += 1

    def mark(self, sent_ns: int, wake_ns: int, deadline_ns: int) -> Gap | None:
        """One cycle's output went out at ``sent_ns`` (the cycle woke at ``wake_ns``, due at ``deadline_ns``).

        Returns the gap it ends, if it ends one longer than the limit, else None.
        """
        ru = resource.getrusage(resource.RUSAGE_THREAD)
        cpu = time.thread_time_ns()
        last, prev, cpu0 = self._last_ns, self._ru, self._cpu_ns
        self._last_ns, self._ru, self._cpu_ns = sent_ns, ru, cpu
        gc0, self._gc_at_last = self._gc_at_last, self.collections
        if last is None:
            self._cpu_first_ns = cpu
        else:
            self.cycle_cpu.add((cpu - cpu0) / 1e9)
        if last is None or sent_ns - last <= self.limit_ns:
            return None
        self.count += 1
        g = Gap(t=last / 1e9, gap_ms=(sent_ns - last) / 1e6, wake_late_ms=(wake_ns - deadline_ns) / 1e6,
                work_ms=(sent_ns - wake_ns) / 1e6,
                cpu_ms=(cpu - cpu0) / 1e6,
                minflt=ru.ru_minflt - prev.ru_minflt, majflt=ru.ru_majflt - prev.ru_majflt,
                nvcsw=ru.ru_nvcsw - prev.ru_nvcsw, nivcsw=ru.ru_nivcsw - prev.ru_nivcsw,
                gc=self.collections - gc0)
        if len(self.events) < GAPS_KEPT:
            self.events.append(g)
        return g

    def summary(self) -> dict[str, Any]:
        return {"limit_ms": self.limit_ns / 1e6, "count": self.count, "collections": self.collections,
                "events": [{**g._asdict(), "cause": g.cause()} for g in self.events]}

    def cpu_summary(self) -> dict[str, Any]:
        """The loop thread's CPU time per cycle (µs: p50, p99, max and the mean), from output to output, and in
        all (``total_s``)."""
        n = self.cycle_cpu.count  # one sample a mark after the first
        total_ns = self._cpu_ns - self._cpu_first_ns if n > 0 else 0
        return {**self.cycle_cpu.summary(1e6), "mean": total_ns / n / 1e3 if n > 0 else float("nan"),
                "total_s": total_ns / 1e9}

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
