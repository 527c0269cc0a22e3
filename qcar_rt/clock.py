"""Absolute-deadline sleeping on CLOCK_MONOTONIC.

:func:`sleep_until` calls ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ...)``
through ctypes where libc has it (Linux), so a late wake-up never shifts later
deadlines; elsewhere it falls back to ``time.sleep`` of the remaining time. Times
are integer nanoseconds of ``time.monotonic_ns()`` (the same clock).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import time

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load() -> object | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.clock_nanosleep
    except (OSError, AttributeError):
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


class RxClock:
    """Maps python-can receive stamps (wall-clock seconds) onto the monotonic time line.

    The offset is measured once; a stamp that is missing or implausible (in the
    future, or more than ``max_age`` old) is replaced by ``fallback`` (the drain time).
    """

    def __init__(self, max_age: float = 1.0) -> None:
        self.offset = time.time() - time.monotonic()
        self.max_age = max_age
        self.fallbacks = 0

    def mono(self, stamp: float, fallback: float) -> float:
        t = stamp - self.offset
        if not stamp or not (fallback - self.max_age < t <= fallback + 1e-4):
            self.fallbacks += 1
            return fallback
        return min(t, fallback)
