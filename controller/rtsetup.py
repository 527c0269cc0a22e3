"""Optional real-time settings; each returns one line for the start-up report, none is required."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os

MCL_CURRENT = 1
MCL_FUTURE = 2


def sched_fifo(priority: int | None) -> str:
    if priority is None:
        return "SCHED_FIFO: off"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError, AttributeError) as exc:
        return f"SCHED_FIFO: failed ({exc}); running SCHED_OTHER"
    return f"SCHED_FIFO: on, priority {priority}"


def mlockall(enable: bool) -> str:
    if not enable:
        return "mlockall: off"
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            return f"mlockall: failed ({os.strerror(ctypes.get_errno())})"
    except (OSError, AttributeError) as exc:
        return f"mlockall: failed ({exc})"
    return "mlockall: on (current and future pages)"


def cpu_affinity(cpu: int | None) -> str:
    if cpu is None:
        return f"CPU affinity: any of {sorted(os.sched_getaffinity(0))}"
    try:
        os.sched_setaffinity(0, {cpu})
    except (OSError, ValueError) as exc:
        return f"CPU affinity: failed ({exc})"
    return f"CPU affinity: pinned to CPU {cpu}"


def gc_freeze(enable: bool) -> str:
    if not enable:
        return "gc.freeze: off"
    gc.collect()
    gc.freeze()
    return f"gc.freeze: on ({gc.get_freeze_count()} objects moved to the permanent generation)"
