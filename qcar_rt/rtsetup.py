"""Optional real-time settings; each returns one line for the start-up report, none is required.

The threading model they serve (a CPython process shares one GIL among its threads):

1. :func:`helper_priority` runs first, in the main thread, before the service starts
   any thread: SCHED_FIFO at ``priority - 1``. Every thread started afterwards
   (housekeeping, telemetry, zenoh's own runtime threads) inherits it, and the
   threads that already exist (numpy's OpenBLAS pool, started at import) are moved
   to it too, so no thread of the process is SCHED_OTHER: a CPU hog or any ordinary
   process cannot preempt a helper while it holds the GIL and so stall the loop
   behind it (priority inversion through the GIL), nor a worker the loop waits for.
2. :func:`loop_priority` then raises the calling (loop) thread alone to ``priority``:
   the loop preempts every helper on its CPU.
3. :func:`switch_interval` shortens the GIL hand-over: a helper that holds the GIL
   when the loop wakes gives it up within this interval (CPython's default is 5 ms).
"""

from __future__ import annotations

import ctypes
import gc
import os
import sys
import threading

from qcar_rt.libc import libc

MCL_CURRENT = 1
MCL_FUTURE = 2
#: GIL switch interval (s) in a real-time process: the longest a helper can keep the loop waiting.
RT_SWITCH_INTERVAL = 2e-4


def _set_fifo(priority: int) -> str | None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError, AttributeError) as exc:
        return str(exc)
    return None


def failures(lines: list[str]) -> list[str]:
    """The start-up report lines of settings that were asked for and could not be applied."""
    return [ln for ln in lines if ": failed" in ln or " failed (" in ln]


def thread_policies(pid: int | str = "self") -> dict[int, tuple[str, int, int]]:
    """Each thread of a process: tid -> (name, scheduling policy, real-time priority), from /proc."""
    out: dict[int, tuple[str, int, int]] = {}
    base = f"/proc/{pid}/task"
    try:
        tids = os.listdir(base)
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"{base}/{tid}/stat") as f:
                stat = f.read()
        except OSError:
            continue  # the thread ended meanwhile
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()  # fields from 3 (state) on: rt_priority is 40, policy 41
        out[int(tid)] = (name, int(fields[38]), int(fields[37]))
    return out


def helper_priority(priority: int | None) -> str:
    """SCHED_FIFO at ``priority - 1`` (at least 1) for every thread of the process now and every one started later."""
    if priority is None:
        return "SCHED_FIFO: off (loop and helpers SCHED_OTHER)"
    helper = max(1, priority - 1)
    err = _set_fifo(helper)
    if err is not None:
        return f"SCHED_FIFO: failed ({err}); running SCHED_OTHER"
    moved = 0
    for tid in thread_policies():
        if tid != threading.get_native_id():
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(helper))
                moved += 1
            except OSError:
                pass  # the thread ended meanwhile
    extra = f" ({moved} thread{'s' if moved != 1 else ''} started before, e.g. by numpy, moved too)" if moved else ""
    return f"SCHED_FIFO: helper threads at priority {helper}{extra}"


def loop_priority(priority: int | None) -> str:
    """SCHED_FIFO at ``priority`` for the calling thread only (the real-time loop)."""
    if priority is None:
        return "SCHED_FIFO: loop off"
    err = _set_fifo(priority)
    if err is not None:
        return f"SCHED_FIFO: loop failed ({err})"
    return f"SCHED_FIFO: loop at priority {priority}"


def leave_loop_priority() -> str:
    """SCHED_OTHER for the calling thread: a loop that has ended must not do its teardown at the loop's priority.

    Four controllers share one CPU at one priority (``qcar-bench --vehicle full``); SCHED_FIFO
    does not preempt among equals, so an instance that stops and then collects its garbage,
    writes its statistics and closes its bus at that priority holds every running loop of the
    CPU: measured here, 18-20 ms gaps in the other three corners' commands at each stop.
    """
    try:
        if os.sched_getscheduler(0) == os.SCHED_OTHER:
            return "SCHED_FIFO: none to leave"
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as exc:
        return f"SCHED_FIFO: leaving it failed ({exc})"
    return "SCHED_FIFO: left (the loop ended; teardown SCHED_OTHER)"


def switch_interval(enable: bool) -> str:
    """Shorten the GIL switch interval to :data:`RT_SWITCH_INTERVAL` (only with SCHED_FIFO)."""
    if not enable:
        return f"GIL switch interval: {sys.getswitchinterval() * 1e3:g} ms (default)"
    sys.setswitchinterval(RT_SWITCH_INTERVAL)
    return f"GIL switch interval: {RT_SWITCH_INTERVAL * 1e6:g} us"


def mlockall(enable: bool) -> str:
    if not enable:
        return "mlockall: off"
    lib = libc()
    if lib is None:
        return "mlockall: failed (no libc)"
    try:
        if lib.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            return f"mlockall: failed ({os.strerror(ctypes.get_errno())})"
    except AttributeError as exc:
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
    """Collect once, move every object to the permanent generation and stop automatic collection.

    A collection holds the GIL for its whole length, a stall of the loop: measured here
    in qcar-ctrl, about 0.1 ms for generation 0 (twice a second), 1 ms for generation 1
    and 11 ms for a full one. The steady state of the loop and of the plant makes no
    reference cycles (a full collection after 30 s of qcar-ctrl at 1 kHz with
    collection off found 0 unreachable objects), so without collection nothing
    accumulates; :func:`gc_pending` counts the tracked objects alive since, for the
    stats, so a change that starts leaking cycles shows.
    """
    if not enable:
        return "gc: automatic collection on"
    # call it before raising the loop's priority: the full collection takes 20-70 ms here, and at the loop's
    # SCHED_FIFO priority on a CPU shared with running loops it held them all that long (qcar-bench --vehicle full)
    gc.collect()
    gc.freeze()
    gc.disable()
    return f"gc: frozen ({gc.get_freeze_count()} objects moved to the permanent generation), automatic collection off"


def gc_pending() -> int:
    """Tracked objects allocated (net) since the last collection: flat in a steady state without cycles."""
    return gc.get_count()[0]
