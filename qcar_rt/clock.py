"""Absolute-deadline sleeping on CLOCK_MONOTONIC.

:func:`sleep_until` calls ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ...)``
through ctypes where libc has it (Linux), so a late wake-up never shifts later
deadlines; elsewhere it falls back to ``time.sleep`` of the remaining time. Times
are integer nanoseconds of ``time.monotonic_ns()`` (the same clock).
"""

from __future__ import annotations

import ctypes
import errno
import math
import time
from collections.abc import Callable

from qcar_rt.libc import libc

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load() -> object | None:
    lib = libc()
    try:
        fn = lib.clock_nanosleep if lib is not None else None
    except AttributeError:
        return None
    if fn is None:
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    return fn


_clock_nanosleep = _load()
#: Which mechanism :func:`sleep_until` uses (reported at start-up).
MECHANISM = "clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)" if _clock_nanosleep else "time.sleep"


def now_ns() -> int:
    return time.monotonic_ns()


def sleep_until(deadline_ns: int) -> None:
    """Sleep until the monotonic clock reaches ``deadline_ns`` (returns at once if it has)."""
    if _clock_nanosleep is not None:
        ts = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
        while True:
            rc = _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None)  # type: ignore[operator]
            if rc != errno.EINTR:  # returns the error number itself, not -1/errno
                return
    else:
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining / 1e9)


def sleep_until_or(deadline_ns: int, should_stop: Callable[[], bool], slice_ns: int = 50_000_000) -> bool:
    """:func:`sleep_until`, waking at least every ``slice_ns`` to ask ``should_stop``; True if asked to stop.

    A slow loop (10 Hz: 100 ms periods) then still honours SIGTERM within one slice.
    """
    while True:
        if should_stop():
            return True
        now = time.monotonic_ns()
        if deadline_ns - now <= slice_ns:
            sleep_until(deadline_ns)
            return should_stop()
        sleep_until(now + slice_ns)


class RxClock:
    """Maps python-can receive stamps (wall-clock seconds) onto the monotonic time line.

    The offset between the two clocks is re-measured by :meth:`resync` (the service
    does it every second: over hours NTP slews the wall clock by milliseconds). A
    stamp that is missing or implausible (after ``fallback``, the time the frame was
    read, or more than ``max_age`` before it) is replaced by ``fallback`` and counted.
    """

    def __init__(self, max_age: float = 1.0) -> None:
        self.offset = 0.0
        self.resync()
        self.max_age = max_age
        self.fallbacks = 0

    def resync(self) -> None:
        """Measure the wall - monotonic offset again.

        The wall clock is read between two monotonic reads, three times; the tightest
        bracket wins, so a preemption between the reads cannot skew the offset.
        """
        best = (math.inf, 0.0)
        for _ in range(3):
            m0 = time.monotonic()
            w = time.time()
            m1 = time.monotonic()
            best = min(best, (m1 - m0, w - 0.5 * (m0 + m1)))
        self.offset = best[1]

    def mono(self, stamp: float, fallback: float) -> float:
        t = stamp - self.offset
        if not stamp or not (fallback - self.max_age < t <= fallback + 1e-4):
            self.fallbacks += 1
            return fallback
        return min(t, fallback)
