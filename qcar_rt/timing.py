"""The timing policy of a fixed-rate loop, as one small pure function.

Deadlines are absolute: cycle k is due at t0 + k * period. If the loop wakes up
after one or more later deadlines have already passed, those cycles are skipped
(counted as overruns), never run back to back in a burst.
"""

from __future__ import annotations

from typing import NamedTuple


class Next(NamedTuple):
    cycle: int  # the cycle to run next
    deadline_ns: int  # when it is due
    skipped: int  # cycles skipped because they were already in the past


def next_cycle(t0_ns: int, period_ns: int, index: int, now_ns: int) -> Next:
    """The cycle after ``index`` given the time ``now_ns`` at which cycle ``index`` finished.

    Normally ``index + 1``; if its deadline (and more) has passed, the latest deadline
    not in the future is run now and the ones in between are skipped.
    """
    nxt = index + 1
    due = t0_ns + nxt * period_ns
    if now_ns <= due:
        return Next(nxt, due, 0)
    latest = (now_ns - t0_ns) // period_ns  # latest deadline already passed
    if latest <= nxt:
        return Next(nxt, due, 0)
    return Next(latest, t0_ns + latest * period_ns, latest - nxt)
