"""One real-time tick loop for qcar's plants, and its clock bookkeeping for the controller service.

:class:`DeadlineLoop` holds the timing policy and nothing else: absolute deadlines on
CLOCK_MONOTONIC (:func:`qcar_rt.timing.next_cycle`: a late cycle skips the deadlines
already past, never runs them back to back), the receive guard before each deadline, the
wake-up lateness and the overruns (:class:`qcar_rt.timing.OverrunLog`, which counts the
events it cannot list), the receive clock's re-sync every :data:`RESYNC_S` and the summary.
What a tick does is the caller's, in the hooks of :class:`TickHooks`:

* the quarter-car plant (:mod:`plant_emulator.busmode`) and the four-corner plant
  (:mod:`plant_emulator.fullbus`) run :meth:`DeadlineLoop.run` with their hooks;
* the controller service's loop answers STATE frames as they come (its own wait,
  :meth:`controller.service.Service._await_slot`), so it uses the pieces :meth:`run` is
  built from: :meth:`DeadlineLoop.start`, :meth:`~DeadlineLoop.deadline`,
  :meth:`~DeadlineLoop.woke` and :meth:`~DeadlineLoop.finish`.

Times are integer nanoseconds of ``time.monotonic_ns()``; reported figures are seconds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol, TypeVar

from qcar_rt.clock import RxClock, now_ns, sleep_until
from qcar_rt.stats import Histogram
from qcar_rt.timing import OverrunLog, next_cycle

#: A tick woken this late (s) is listed (``late_events``: deadline, lateness), at most LATE_EVENTS_KEPT of them.
LATE_EVENT_S = 0.002
LATE_EVENTS_KEPT = 200
#: Each overrun is listed (``overrun_events``: deadline, end of the late tick's work, cycles skipped) up to this
#: many (fixed memory over hours); overruns past it are only counted (``overrun_events_dropped``). A soak judges
#: each listed overrun beside the stall witness and every dropped one as unexplained (``hil.soak``).
OVERRUN_EVENTS_KEPT = 100_000
#: Frames are read as they arrive until this long (s) before a deadline; the rest at the tick.
RX_GUARD_S = 150e-6
#: The receive clock (python-can's wall-clock stamps onto the monotonic line) is re-measured this often (s):
#: over hours NTP slews the wall clock by milliseconds.
RESYNC_S = 1.0
#: The first deadline is this many periods after :meth:`DeadlineLoop.run` starts (the peers' first frames).
LEAD_PERIODS = 20


class _Stamped(Protocol):
    """A received frame as :meth:`DeadlineLoop.stamped` reads it (python-can's message)."""

    @property
    def timestamp(self) -> float: ...


_F = TypeVar("_F", bound=_Stamped)


class TickHooks(Protocol):
    """What a tick loop's owner supplies to :meth:`DeadlineLoop.run`; each is called on the loop thread."""

    def wait_rx(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a frame; True if one may be waiting, False at once if it cannot wait."""

    def on_rx(self, k: int) -> None:
        """Between deadlines: take the frames waiting, as if tick ``k`` (the coming one) had read them."""

    def before_sleep(self, k: int) -> None:
        """Just before sleeping to tick ``k``'s deadline (work that may be done ahead of it)."""

    def on_tick(self, k: int, woke_ns: int) -> None:
        """Tick ``k``, woken at ``woke_ns``: the frame's work and its frames."""


class DeadlineLoop:
    """The deadline policy of one fixed-rate real-time loop (see the module docstring).

    Parameters
    ----------
    period_s
        The loop's period, s.
    last_cycle
        The last cycle :meth:`run` runs (None: until asked to stop).
    overrun_events_kept
        How many overruns are listed; later ones are counted in ``OverrunLog.dropped``.
    progress
        Called with one line each second of loop time by :meth:`run` (None: quiet).
    """

    def __init__(self, period_s: float, last_cycle: int | None = None, *,
                 overrun_events_kept: int = OVERRUN_EVENTS_KEPT,
                 progress: Callable[[str], None] | None = None) -> None:
        self.period_s = period_s
        self.period_ns = round(period_s * 1e9)
        self.last_cycle = last_cycle
        self.progress = progress
        self.overruns = OverrunLog(overrun_events_kept)
        self.late = Histogram()  # wake-up lateness of every tick, s
        self.late_events: list[tuple[float, float]] = []  # (deadline, lateness) of the worst wake-ups, monotonic s
        self.rxclock = RxClock()
        self.t0_ns = 0
        self.ticks = 0  # ticks :meth:`run` ran (the skipped ones are in ``overruns``)
        self._resync_every = max(1, round(RESYNC_S / period_s))
        self._resync_due = 0
        self._report_every = max(1, round(1.0 / period_s))  # cycles between progress lines: one a second
        self._report_due = 0

    # --- the pieces --------------------------------------------------------------

    def start(self, t0_ns: int) -> None:
        """Cycle 0 is due at ``t0_ns``."""
        self.t0_ns = t0_ns
        self._resync_due = self._resync_every
        self._report_due = self._report_every

    @property
    def t0_mono(self) -> float:
        """Cycle 0's deadline, monotonic seconds."""
        return self.t0_ns / 1e9

    def deadline(self, k: int) -> int:
        """Cycle ``k``'s deadline, ns."""
        return self.t0_ns + k * self.period_ns

    def woke(self, deadline_ns: int, woke_ns: int) -> None:
        """Real-time: the loop woke at ``woke_ns`` for the cycle due at ``deadline_ns`` (its lateness noted)."""
        late = (woke_ns - deadline_ns) / 1e9
        self.late.add(late)
        if late > LATE_EVENT_S and len(self.late_events) < LATE_EVENTS_KEPT:
            self.late_events.append((deadline_ns / 1e9, late))

    def finish(self, k: int, done_ns: int) -> int:
        """Real-time: cycle ``k``'s work ended at ``done_ns``; the cycle to run next.

        The deadlines already past are skipped and noted as one overrun; the receive clock is re-measured
        when :data:`RESYNC_S` has passed (by cycle count, so a skip never postpones it).
        """
        nxt = next_cycle(self.t0_ns, self.period_ns, k, done_ns)
        if nxt.skipped:
            self.overruns.note(self.deadline(k), done_ns, nxt.skipped)
        if nxt.cycle >= self._resync_due:
            self.rxclock.resync()
            self._resync_due = nxt.cycle + self._resync_every
        return nxt.cycle

    def sim_time(self, stamp: float, read_mono: float, cap: float) -> float:
        """A frame's receive stamp (python-can, wall-clock s; read at monotonic ``read_mono``) as loop time
        (s after cycle 0's deadline), never later than ``cap``: the tick that reads it."""
        return min(self.rxclock.mono(stamp, read_mono) - self.t0_mono, cap)

    def stamped(self, frames: Iterable[_F], read_mono: float, cap: float) -> Iterator[tuple[_F, float]]:
        """Each of ``frames`` (python-can messages read at monotonic ``read_mono``) with its :meth:`sim_time`."""
        for f in frames:
            yield f, self.sim_time(f.timestamp, read_mono, cap)

    # --- the loop ----------------------------------------------------------------

    def run(self, hooks: TickHooks, should_stop: Callable[[], bool]) -> int:
        """Run cycles from 0 to :attr:`last_cycle` (or until ``should_stop``); the cycle it would run next.

        Before each deadline: frames as they arrive (``hooks.on_rx``) until :data:`RX_GUARD_S` before it, then
        ``hooks.before_sleep``, the sleep to the deadline and ``hooks.on_tick``.
        """
        period_ns, guard_ns = self.period_ns, round(RX_GUARD_S * 1e9)
        self.start(now_ns() + LEAD_PERIODS * period_ns)
        last = self.last_cycle
        k = 0
        while (last is None or k <= last) and not should_stop():
            deadline = self.t0_ns + k * period_ns
            while (left := deadline - guard_ns - now_ns()) > 0 and hooks.wait_rx(left / 1e9):
                hooks.on_rx(k)
            hooks.before_sleep(k)
            sleep_until(deadline)
            woke = now_ns()
            self.woke(deadline, woke)
            self.ticks += 1
            hooks.on_tick(k, woke)
            if self.progress is not None and k >= self._report_due:
                self._report_due = k + self._report_every
                total = "" if last is None else f" of {last * self.period_s:g} s"
                self.progress(f"t = {k * self.period_s:.0f} s{total}")
            k = self.finish(k, now_ns())
        return k

    def summary(self, cycles: int) -> dict[str, Any]:
        """The loop's timing figures, the overrun ratio over ``cycles`` (for a summary dict; µs for histograms)."""
        o = self.overruns
        return {"ticks": self.ticks, "overruns": o.skipped, "overrun_ratio": o.skipped / max(cycles, 1),
                "wake_late_us": self.late.summary(1e6), "late_events": self.late_events,
                "overrun_events": o.events, "overrun_events_dropped": o.dropped}

