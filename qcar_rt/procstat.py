"""What a process costs, read from the kernel: its CPU time (every thread) and its memory.

For the services' ``--stats-json`` (``cpu``, ``memory``): an operator sees the share of a CPU a
controller takes and how much memory it holds locked, without ``ps`` or ``/proc`` by hand. Not for
the loop: each call is a system call or a small file read.
"""

from __future__ import annotations

import resource
from pathlib import Path

#: The /proc/self/status fields :func:`memory_kb` reports, and the names it gives them.
STATUS_FIELDS = {"VmRSS": "rss_kb", "VmHWM": "peak_rss_kb", "VmLck": "locked_kb"}


def process_cpu_s() -> float:
    """User and system CPU time of the whole process, every thread, so far (s)."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def memory_kb(status: Path = Path("/proc/self/status")) -> dict[str, int]:
    """Resident, peak resident and locked memory (kB) from ``status``; {} where it cannot be read."""
    try:
        text = status.read_text()
    except OSError:
        return {}
    out: dict[str, int] = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in STATUS_FIELDS and rest.split():
            out[STATUS_FIELDS[key]] = int(rest.split()[0])
    return out
