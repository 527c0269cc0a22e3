"""The timing policy of a fixed-rate loop, as one small pure function.

Deadlines are absolute: cycle k is due at t0 + k * period. If the loop wakes up
after one or more later deadlines have already passed, those cycles are skipped
(counted as overruns), never run back to back in a burst.
"""

from __future__ import annotations

from typing import NamedTuple

#: Loop rates qcar's loops accept (Hz), the controller's and the plants' (``--rate``, a scenario's period):
#: below, the mode timing is meaningless; above, a Python loop under SCHED_FIFO would only spin.
RATE_MIN_HZ = 10.0
RATE_MAX_HZ = 5000.0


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


class OverrunLog:
    """A real-time loop's overruns: each one listed, up to ``kept`` (fixed memory over hours), and the skipped
    cycles of those past it counted in :attr:`dropped`, so that a verdict never reads an unlisted overrun as
    none (``hil.verdict.unexplained_plant_overruns`` counts them as unexplained).

    :attr:`events` holds ``(deadline, end of the late cycle's work, cycles skipped)``, seconds of
    CLOCK_MONOTONIC; :attr:`skipped` every cycle skipped, listed or not.
    """

    __slots__ = ("dropped", "events", "kept", "skipped")

    def __init__(self, kept: int) -> None:
        self.kept = kept
        self.events: list[tuple[float, float, int]] = []
        self.skipped = 0
        self.dropped = 0

    def note(self, deadline_ns: int, done_ns: int, skipped: int) -> None:
        """Real-time: one overrun of ``skipped`` cycles (an append while there is room, else a count)."""
        self.skipped += skipped
        if len(self.events) < self.kept:
            self.events.append((deadline_ns / 1e9, done_ns / 1e9, skipped))
        else:
            self.dropped += skipped
