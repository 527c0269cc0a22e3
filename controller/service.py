"""The fixed-rate service loop around :class:`~controller.core.SuspensionController`.

Threading model (measured in ``bench/bench_soak.py``; see docs/operator.md, "Threading model"):

* **loop thread** (the main thread; SCHED_FIFO at ``--sched-fifo`` when given): bus
  I/O and the controller's ``update`` only. Cycle k owns the slot between deadlines
  k-1 and k: from deadline k-1 on it waits on the bus socket, and runs as soon as this
  corner's STATE arrives (it answers a state at once), or at deadline k if none comes
  (so modes, timeouts and status frames tick at the fixed rate whatever the plant
  does). It drains the bus (:class:`can_db.bus.BusReader`: bad frames are dropped one
  at a time and counted), runs one cycle with the time the frames were read, sends the
  command (non-blocking, newest wins) and, at their periods, the status frames. A
  cycle never starts before the previous slot's deadline, so the rate stays fixed:
  two states in one slot are answered one slot apart, with one exception: a slot
  after one whose cycle ran on its deadline without a STATE may answer a second
  STATE at once (the first is usually that slot's late state; else every later state
  would wait a slot behind). ``fixed_phase`` runs every
  cycle at its deadline instead (the grid alone, for comparison). Statistics are
  fixed-cost histograms (:class:`qcar_rt.stats.Histogram`), never a sort.
* **housekeeping thread** (SCHED_FIFO one below the loop): log lines, sd_notify
  (``WATCHDOG=1`` only while the loop's heartbeat advances, ``STATUS=``). It reads a
  few counters the loop updates and holds the GIL for microseconds at a time. On
  SIGHUP it reloads the gains: the check (TOML, numpy, the LMIs) runs in a child
  process (``python -m controller.trust``, spawned SCHED_OTHER by
  :func:`qcar_rt.spawn.run_sched_other`: a forked child would run its whole start-up
  at this thread's FIFO priority), so only the file's parse
  (a few milliseconds of Python, handed over at every GIL switch interval) happens
  here; the loop takes the staged file between two cycles
  (:meth:`SuspensionController.stage`).
* **telemetry thread** and zenoh's threads (also one below the loop): batches.
* **bus-log thread** (``--log-bus`` only; one below the loop): every 50 ms it writes the
  frames the loop appended to a bounded queue (:class:`can_db.buslog.BusLog`); a full
  queue drops and counts, it never blocks the loop.

Missed deadlines are skipped and counted (:func:`qcar_rt.timing.next_cycle`). Any
exception in the loop still sends the zero-force STOPPED command and a final
CTRL_STATUS before it propagates (the CLI then exits 1).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import can

from can_db import Kind, Mode, cycle_time_s
from can_db.bus import BusReader, LatestSender
from controller.bank import SAFE
from controller.core import RELOAD_RAMP_S, LawChange, MemberChange, SuspensionController, Transition
from controller.health import DEGRADED_BELOW, RECOVERED_ABOVE
from controller.lockstep import StateClock
from controller.sdnotify import Notifier, watchdog_interval
from qcar_rt.clock import now_ns, sleep_until, sleep_until_or
from qcar_rt.cycleprofile import CycleProfile
from qcar_rt.deadline import DeadlineLoop
from qcar_rt.errortally import ErrorTally
from qcar_rt.gapprobe import GapProbe
from qcar_rt.procstat import memory_kb, process_cpu_s
from qcar_rt.rtsetup import gc_pending
from qcar_rt.spawn import run_sched_other
from qcar_rt.stats import Histogram
from telemetry.schema import ControlRow, TimingRow

if TYPE_CHECKING:
    from can_db.buslog import BusLog
    from qcar_model.gainsfile import GainsFile
    from telemetry.publisher import Telemetry

#: The reload check (a child process) must answer within this long (s), else the reload is refused.
RELOAD_CHECK_TIMEOUT_S = 60.0
#: A gap between two commands longer than this many periods (and GAP_MIN_S) is recorded with what held the loop
#: (:mod:`qcar_rt.gapprobe`, in the stats' ``gaps``) ...
GAP_PERIODS = 4
GAP_MIN_S = 0.004
#: ... and one of at least this long (the soak's FORCE_CMD gap limit) is said in the journal, at most
#: GAP_LINES_MAX times a run.
GAP_LOG_S = 0.010
GAP_LINES_MAX = 50
#: Overruns listed in --stats-json (deadline, end of the late cycle's work, cycles skipped); later ones only counted
OVERRUN_EVENTS_LISTED = 1000
#: The loop's stages as ``--profile-cycle`` counts them (:class:`qcar_rt.cycleprofile.CycleProfile`): waiting
#: (sleeping to the slot, waiting on the socket, and the wake-ups), reading the frames, ``update()`` (E2E, decode,
#: the law, the command's encoding), sending the command, the telemetry rows, the journal lines and periodic status
#: frames, and the loop's own bookkeeping (histograms, the gap probe, the next deadline).
PROFILE_STAGES = ("wait", "receive", "update", "send", "telemetry", "journal and status frames", "bookkeeping")
_WAIT, _RECEIVE, _UPDATE, _SEND, _TELEMETRY, _JOURNAL, _BOOKKEEPING = range(len(PROFILE_STAGES))


def _member_name(k: int) -> str:
    return "safe member" if k == SAFE else f"member {k}"


def _transition_level(tr: Transition) -> int:
    """A mode change's log level: leaving control (FAILSAFE, DEGRADED) is a warning, the rest information."""
    return logging.WARNING if tr.new in (Mode.FAILSAFE, Mode.DEGRADED) else logging.INFO


class Housekeeping(threading.Thread):
    """Off-loop duties: log lines, sd_notify watchdog and status, gains reloads (SIGHUP sets ``reload``)."""

    def __init__(self, service: Service, notifier: Notifier, log: logging.Logger, tick: float = 0.05,
                 gains_path: str | None = None, allow_uncertified: bool = False) -> None:
        super().__init__(name="qcar-housekeeping", daemon=True)
        self.svc = service
        self.notifier = notifier
        self.log = log
        self.tick = tick
        self.wd = watchdog_interval()
        self.stop = threading.Event()
        #: set once READY=1 is sent: the periodic STATUS waits for it (systemd reads the order)
        self.ready = threading.Event()
        self.watchdogs = 0
        self.reload = threading.Event()
        self.gains_path = gains_path
        self.allow_uncertified = allow_uncertified
        self.reloads = {"switched": 0, "refused": 0, "unchanged": 0}
        self._switching: GainsFile | None = None

    def run(self) -> None:
        try:
            self._duties()
        except Exception as exc:  # never die silently: systemd's watchdog then restarts the service
            self.log.error(f"housekeeping stopped: {type(exc).__name__}: {exc}")

    def _duties(self) -> None:
        last_beat = self.svc.heartbeat  # the first WATCHDOG=1 waits for the loop's first cycles (after READY=1)
        next_wd = next_status = time.monotonic()
        while not self.stop.wait(self.tick):
            self.flush_log()
            if self._switching is not None and self.svc.ctrl.pending is None:
                self._switched()
            if self.reload.is_set() and self._switching is None:  # one switch at a time
                self.reload.clear()
                self.reload_gains()
            now = time.monotonic()
            if self.wd is not None and now >= next_wd:
                beat = self.svc.heartbeat
                if beat != last_beat:  # the loop is cycling: only then
                    self.notifier.notify("WATCHDOG=1")
                    self.watchdogs += 1
                last_beat = beat
                next_wd = now + self.wd
            if now >= next_status and self.ready.is_set():  # READY=1 (with its STATUS) goes first
                self.notifier.notify("STATUS=" + self.svc.status_line())
                next_status = now + 1.0
        self.flush_log()

    def reload_gains(self) -> None:
        """Check the gains file again in a child process, then stage it for the loop (or refuse it).

        The check (TOML, numpy, the LMIs) runs in ``python -m controller.trust``, a
        process of its own, SCHED_OTHER, so it never holds this process's GIL; only
        the file's parse is done here, and its content hash must be the one the child
        checked.
        """
        from qcar_model.gainsfile import GainsFileError, load_gains

        self.notifier.notify("RELOADING=1")
        ctrl = self.svc.ctrl
        path = self.gains_path
        started = time.monotonic()
        if path is None:
            self._refuse("no gains file to reload")
            return
        cmd = [sys.executable, "-m", "controller.trust", path, *(["--allow-uncertified"] * self.allow_uncertified)]
        try:  # SCHED_OTHER from its first instruction: its start-up must not run at our priority
            r = run_sched_other(cmd, RELOAD_CHECK_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            self._refuse(f"the check did not run: {exc}")
            return
        if r.returncode != 0:
            why = (r.stderr.strip().splitlines() or [f"the check exited {r.returncode}"])[-1]
            self._refuse(why)
            return
        verdict, _, checked = r.stdout.strip().partition(" ")
        try:
            gains = load_gains(path)
        except GainsFileError as exc:
            self._refuse(str(exc))
            return
        if gains.content_hash != checked:
            self._refuse(f"{path}: the file changed while it was being checked")
            return
        if checked == ctrl.gains_file.content_hash:
            self.reloads["unchanged"] += 1
            self.log.info(f"reload: {path} has the running gains ({checked[:19]}): nothing to switch")
            self.notifier.notify("READY=1")
            return
        ctrl.stage(gains, verdict == "certified")
        self._switching = gains
        self.log.info(f"reload: {path} checked in {(time.monotonic() - started) * 1e3:.0f} ms ({verdict}, "
                      f"hash {checked[:19]}): switching, blended over {RELOAD_RAMP_S * 1e3:g} ms")

    def _refuse(self, why: str) -> None:
        self.reloads["refused"] += 1
        self.log.warning(f"reload refused: {why}; keeping gains {self.svc.ctrl.gains_file.content_hash[:19]}")
        self.notifier.notify("READY=1")

    def _switched(self) -> None:
        g = self.svc.ctrl.gains_file
        self._switching = None
        self.reloads["switched"] += 1
        self.log.info(f"gains switched: {g.path}, hash {g.content_hash[:19]}, "
                      f"{'certified' if self.svc.ctrl.params.certified else 'NOT certified'}")
        self.notifier.notify("READY=1")

    def flush_log(self) -> None:
        q = self.svc.log_queue
        while q:
            level, msg = q.popleft()
            self.log.log(level, msg)


class Service:
    """Runs ``controller`` on ``bus`` until ``should_stop()`` or ``duration`` seconds."""

    def __init__(self, controller: SuspensionController, bus: can.BusABC, telemetry: Telemetry | None = None,
                 fixed_phase: bool = False, fd: bool = False, lockstep: bool = False) -> None:
        self.ctrl = controller
        #: the plant's clock instead of the wall clock for the controller (a lock-step bench, controller.lockstep)
        self.lockstep = lockstep
        self.telemetry = telemetry
        self.bus = bus
        self.tx = LatestSender(bus, fd)  # fd: CAN FD frames, the four-corner bus (can_db.bus, Framing)
        self.reader = BusReader(bus, fd=fd)
        #: answer each STATE as it arrives (needs a bus with a file descriptor; else the grid alone)
        self.at_once = not fixed_phase and self.reader.can_wait
        self.early_cycles = 0  # cycles run on a STATE's arrival, before their deadline
        self.second_answers = 0  # of them: a slot's second, after a deadline cycle without a STATE (at once)
        #: the loop's deadlines, wake-up lateness (its jitter), overruns and receive clock (qcar_rt.deadline)
        self.clock = DeadlineLoop(controller.params.period, overrun_events_kept=OVERRUN_EVENTS_LISTED)
        self.rxclock = self.clock.rxclock
        #: every frame read and sent, to a file (``--log-bus``): an append per frame, the writing elsewhere
        self.bus_log: BusLog | None = None
        #: (logging level, line) for the housekeeping thread to write (the loop does no I/O but the bus)
        self.log_queue: collections.deque[tuple[int, str]] = collections.deque(maxlen=1000)
        self.heartbeat = 0
        self.cycles = 0
        self.send_errors = ErrorTally()
        self._nonfinite_logged = False
        self._degraded_logged = False  # the actuator-degraded state last said in the journal
        self.jitter = self.clock.late  # deadline cycles only (an early one is not late)
        self.compute = Histogram()
        self.latency = Histogram()
        self.latency_window = Histogram()  # since the last CTRL_INFO frame
        self.transitions: collections.deque[Transition] = collections.deque(maxlen=1000)
        #: gaps between commands, with the loop thread's own counters over each (made in run: the period is known)
        self.gaps: GapProbe | None = None
        #: the loop's span: monotonic start, process CPU at start, then both at its end (s; run)
        self._span = (math.nan, math.nan, math.nan, math.nan)
        self._gap_lines = 0
        self.member_changes: collections.deque[MemberChange] = collections.deque(maxlen=1000)
        self.law_changes: collections.deque[LawChange] = collections.deque(maxlen=1000)
        #: the loop thread's CPU per stage of each cycle (``--profile-cycle``; None: not measured, no cost)
        self.profile: CycleProfile | None = None

    @property
    def overruns(self) -> int:
        """Cycles skipped because their deadline had passed (the loop skips, never bursts)."""
        return self.clock.overruns.skipped

    def status_line(self) -> str:
        ctrl = self.ctrl
        return (f"{ctrl.mode.name} cycles={self.cycles} overruns={self.overruns} rejected={ctrl.rejected()} "
                f"dropped={self.reader.dropped()} transitions={ctrl.counts.mode_transitions} "
                f"latency_p99_us={self.latency.percentile(99) * 1e6:.0f}")

    def _read(self) -> tuple[list[tuple[int, bytes, float]], int]:
        """The frames waiting now, each stamped on the monotonic line, and the time they were read (ns)."""
        frames, note = self.reader.read_frames(raw=True)
        if note is not None:
            self.log_queue.append(note)
        read_ns = now_ns()
        if not frames:
            return frames, read_ns
        if self.bus_log is not None:
            fd = self.tx.fd
            for fid, payload, stamp in frames:
                self.bus_log.rx_frame(fid, payload, stamp, fd)
        read = read_ns / 1e9
        mono = self.rxclock.mono
        return [(fid, payload, mono(stamp, read)) for fid, payload, stamp in frames], read_ns

    def _await_state(self, deadline: int, should_stop: Callable[[], bool],
                     slice_ns: int = 50_000_000) -> tuple[list[tuple[int, bytes, float]], int, bool] | None:
        """Frames read until this corner's STATE arrives or ``deadline`` (ns) passes; None if asked to stop.

        Returns (frames, time of the last read in ns, whether the STATE came before the deadline).
        """
        state_id = self.ctrl.state_id
        got: list[tuple[int, bytes, float]] = []
        prof = self.profile
        while True:
            frames, read_ns = self._read()
            if prof is not None:
                prof.mark(_RECEIVE)
            got += frames
            for f in frames:
                if f[0] == state_id:
                    return got, read_ns, True
            left = deadline - now_ns()
            if left <= 0:
                return got, read_ns, False
            if should_stop():
                return None
            if self.reader.failing:  # a failed socket may stay readable: never spin on it, wait for the deadline
                sleep_until(min(deadline, now_ns() + slice_ns))
            elif not self.reader.wait(min(left, slice_ns) / 1e9):
                sleep_until(min(deadline, now_ns() + slice_ns))  # timed out (or cannot wait): on to the deadline
            if prof is not None:
                prof.mark(_WAIT)

    def _await_slot(self, slot_ns: int, deadline_ns: int, should_stop: Callable[[], bool],
                    slice_ns: int = 50_000_000) -> bool:
        """Until the slot opens at ``slot_ns`` (ns); True if asked to stop.

        It waits on the bus socket rather than on the clock, until ``deadline_ns`` at most: a
        state arriving after the slot opened then wakes the loop once, where a sleep to the slot
        and a second wait on the socket would wake it twice (a wake-up costs 20-70 µs of CPU on a
        VM, the bus I/O's order of magnitude). A frame before the slot opens is left in the socket
        and the loop sleeps on to the slot: no cycle starts early.
        """
        if should_stop():
            return True
        now = now_ns()
        if now >= slot_ns:
            return False
        reader = self.reader
        if not reader.failing:  # a failed socket may stay readable: the clock alone
            reader.wait(min(deadline_ns - now, slice_ns) / 1e9)
            if now_ns() >= slot_ns:
                return should_stop()
        # before the slot still: a frame came early, the wait failed or its slice ended: the clock, to the slot
        return sleep_until_or(slot_ns, should_stop, slice_ns)

    def _send(self, frame: tuple[int, bytes]) -> None:
        try:
            self.tx.send(*frame)
        except (can.CanError, OSError) as exc:
            first = self.send_errors.note(exc)
            if first is not None:  # said once in the journal (the housekeeping thread writes it)
                self.log_queue.append((logging.WARNING, f"a send failed ({first}); later failures are counted in "
                                                        "bus_errors"))
            return
        if self.bus_log is not None:
            self.bus_log.tx(*frame, self.tx.fd)

    def run(self, should_stop: Callable[[], bool], duration: float | None = None) -> None:
        """The loop; whatever ends it (stop, duration, an exception), the last frames are zero force + status."""
        self.gaps = GapProbe(max(GAP_PERIODS * self.ctrl.params.period, GAP_MIN_S))
        self._span = (time.monotonic(), process_cpu_s(), math.nan, math.nan)
        try:
            self._loop(should_stop, duration)
        except BaseException as exc:
            self.log_queue.append((logging.ERROR, f"loop failed: {type(exc).__name__}: {exc}; sending zero force"))
            raise
        finally:
            self._span = (*self._span[:2], time.monotonic(), process_cpu_s())
            self._stop_actuator()
            self.gaps.close()

    def _stop_actuator(self) -> None:
        ctrl = self.ctrl
        self._send(ctrl.deactivate(now_ns() / 1e9))
        self._send(ctrl.status_frame(self.overruns, self.reader.dropped()))
        for _ in range(100):
            if self.tx.flush() == 0:
                break
            time.sleep(0.001)
        self.log_queue.append((logging.INFO, f"mode {ctrl.mode.name}: zero force sent, final status sent"))

    def _loop(self, should_stop: Callable[[], bool], duration: float | None) -> None:
        ctrl = self.ctrl
        gaps = self.gaps
        assert gaps is not None  # made by run()
        period = ctrl.params.period
        period_ns = round(period * 1e9)
        status_every = max(1, round(cycle_time_s(Kind.CTRL_STATUS) / period))
        info_every = max(1, round(cycle_time_s(Kind.CTRL_INFO) / period))
        health_every = max(1, round(cycle_time_s(Kind.CTRL_HEALTH) / period))
        # the next cycle each periodic frame is due at: an overrun that skips the due cycle sends it at the next
        # one that runs (a test of cycle % every == 0 would skip the frame for a whole period)
        status_due = info_due = health_due = 0
        t0 = now_ns() + period_ns
        self.clock.start(t0)
        end_cycle = None if duration is None else round(duration / period)
        ctrl.activate(t0 / 1e9 - period)
        clock = StateClock(ctrl.state_id, period, t0 / 1e9 - period) if self.lockstep else None
        cycle = 0
        prev_wake = t0 - period_ns
        # At once: one cycle per slot, answering the slot's first STATE or running on the deadline. A
        # slot after a deadline cycle without a STATE ("owed": that state may still be on its way) may
        # answer a second STATE: else one late state takes the next slot, its successor waits for the
        # slot after, and so on; every state then waits most of a period (seen: p50 0.2 -> 0.9 ms).
        owed = repeat = False
        carried: list[tuple[int, bytes, float]] = []  # frames read in a repeated slot that ended without a state
        prof = self.profile
        while end_cycle is None or cycle < end_cycle:
            deadline = self.clock.deadline(cycle)
            second = False  # this cycle is a slot's second answer (its status frames went with the first)
            if self.at_once:
                if self._await_slot(deadline - period_ns, deadline, should_stop):  # no cycle before the slot
                    break
                if prof is not None:
                    prof.mark(_WAIT)
                got = self._await_state(deadline, should_stop)
                if got is None:
                    break
                frames, read_ns, early = got
                if carried:
                    frames, carried = carried + frames, []
                if repeat:
                    repeat = False
                    if not early:  # no second state: the slot had its cycle; the frames go to the next one
                        carried = frames
                        owed = True  # as after a deadline cycle: this slot's own state may come late yet
                        cycle = self.clock.finish(cycle, now_ns())
                        continue
                    second = True
                    self.second_answers += 1
                wake = now_ns()
                if early:
                    self.early_cycles += 1
                else:
                    self.clock.woke(deadline, wake)
            else:
                if sleep_until_or(deadline, should_stop):
                    break
                if prof is not None:
                    prof.mark(_WAIT)
                wake = now_ns()
                self.clock.woke(deadline, wake)
                frames, read_ns = self._read()
                if prof is not None:
                    prof.mark(_RECEIVE)
            now = mono = read_ns / 1e9
            state_wall: float | None = None
            if clock is None:
                out = ctrl.update(now, (wake - prev_wake) / 1e9, frames)
            else:
                frames, now, state_wall = clock.restamp(frames)
                out = ctrl.update(now, period, frames)
            if prof is not None:
                prof.mark(_UPDATE)
            prev_wake = wake
            self._send((out.frame_id, out.payload))
            sent = now_ns()
            if prof is not None:
                prof.mark(_SEND)
            self.compute.add((sent - wake) / 1e9)
            gap = gaps.mark(sent, wake, deadline)
            if gap is not None and gap.gap_ms >= GAP_LOG_S * 1e3 and self._gap_lines < GAP_LINES_MAX:
                self._gap_lines += 1
                self.log_queue.append((logging.WARNING, f"no command for {gap.gap_ms:.1f} ms: {gap.cause()}"
                                       + (" (further gaps: stats only)" if self._gap_lines == GAP_LINES_MAX else "")))
            latency = math.nan
            if out.state_rx is not None:  # on the wall clock, in lock-step too
                latency = sent / 1e9 - (out.state_rx if state_wall is None else state_wall)
                self.latency.add(latency)
                self.latency_window.add(latency)
            if prof is not None:
                prof.mark(_BOOKKEEPING)
            tel = self.telemetry
            if tel is not None:  # two row copies into a bounded buffer; the publishing is elsewhere
                force, mode, _, saturated, clamped, _, _, fallback, mismatch = out.values
                x1, x2, x3, x4 = ctrl.state
                h1, h2, h3, h4 = ctrl.h
                est = ctrl.health
                tel.append("control", ControlRow(
                    mono=mono, x1=x1, x2=x2, x3=x3, x4=x4, h1=h1, h2=h2, h3=h3, h4=h4, force=force,
                    mode=int(mode), saturated=saturated, premise_clamped=clamped, fallback=fallback,
                    premise_mismatch=mismatch, m_a_est=est.m_a, m_a_confidence=est.confidence,
                    degraded=est.degraded, member=ctrl.active_member))
                tel.append("timing", TimingRow(
                    mono=mono, jitter_us=(wake - deadline) / 1e3, compute_us=(sent - wake) / 1e3,
                    latency_us=latency * 1e6, overruns=self.overruns))
            if prof is not None:
                prof.mark(_TELEMETRY)
            mc = ctrl.member_change
            if mc is not None:  # one journal line per bank switch (formatted by the logging thread's queue reader)
                ctrl.member_change = None
                self.member_changes.append(mc)
                self.log_queue.append((logging.WARNING if mc.new == SAFE and mc.reason.startswith(("fast", "stroke"))
                                       else logging.INFO, f"bank: {_member_name(mc.old)} -> {_member_name(mc.new)}: "
                                                          f"{mc.reason}"))
            lc = ctrl.law_change
            if lc is not None:  # one journal line each time the vehicle law stops or starts acting
                ctrl.law_change = None
                self.law_changes.append(lc)
                runs = "the law's fallback" if ctrl.law_has_fallback else "its corner design"
                self.log_queue.append((logging.INFO, "vehicle law acts: " + lc.reason) if lc.acting else
                                      (logging.WARNING, f"vehicle law off, {ctrl.params.corner.name} runs {runs}: "
                                                        f"{lc.reason}"))
            if out.transition is not None:
                tr = out.transition
                self.transitions.append(tr)
                self.log_queue.append((_transition_level(tr), f"mode {tr.old.name} -> {tr.new.name}: {tr.reason}"))
                if ctrl.counts.nonfinite and not self._nonfinite_logged:
                    self._nonfinite_logged = True
                    self.log_queue.append((logging.WARNING,
                                           "non-finite force: zero force sent (later ones are counted in stats)"))
            if cycle >= status_due and not second:
                status_due = cycle - cycle % status_every + status_every
                self._send(ctrl.status_frame(self.overruns, self.reader.dropped()))
            if cycle >= health_due and not second:
                health_due = cycle - cycle % health_every + health_every
                self._send(ctrl.health_frame())
                h = ctrl.health
                if h.degraded is not self._degraded_logged:  # one line per change (the estimator's hysteresis)
                    self._degraded_logged = h.degraded
                    self.log_queue.append(
                        (logging.WARNING, f"actuator degraded: estimated m_a {h.m_a:.2f} (confidence "
                                          f"{h.confidence:.2f}), below {DEGRADED_BELOW:g}") if h.degraded else
                        (logging.INFO, f"actuator recovered: estimated m_a {h.m_a:.2f} (confidence "
                                       f"{h.confidence:.2f}), above {RECOVERED_ABOVE:g}"))
            if cycle >= info_due and not second:
                info_due = cycle - cycle % info_every + info_every
                self._send(ctrl.info_frame(self.latency_window.percentile(99)))
                self.latency_window.reset()
            if prof is not None:
                prof.mark(_JOURNAL)
            self.cycles += 1
            self.heartbeat += 1
            if self.at_once:
                if early and owed and not second:  # the last slot's late state, answered: this slot's may come yet
                    repeat, owed = True, False
                    if prof is not None:
                        prof.mark(_BOOKKEEPING)
                        prof.end()
                    continue
                owed = not early
            cycle = self.clock.finish(cycle, now_ns())  # the deadlines past are skipped; the receive clock re-synced
            if prof is not None:
                prof.mark(_BOOKKEEPING)
                prof.end()

    def stats(self) -> dict[str, Any]:
        ctrl = self.ctrl
        return {
            "cycles": self.cycles,
            "overruns": self.overruns,
            "overrun_ratio": self.overruns / max(self.cycles + self.overruns, 1),
            "overrun_events": self.clock.overruns.events,  # (deadline, end of the cycle's work, skipped), mono s
            "overrun_events_dropped": self.clock.overruns.dropped,
            "jitter_us": self.jitter.summary(1e6),  # deadline cycles only (an early one is not late)
            "answer_at_once": self.at_once,
            "early_cycles": self.early_cycles,
            "second_answers": self.second_answers,
            "compute_us": self.compute.summary(1e6),
            "latency_us": self.latency.summary(1e6),
            "mode": ctrl.mode.name,
            **dataclasses.asdict(ctrl.counts),  # the controller's counters, whole (controller.core.Counters)
            "transitions": [{"t": tr.time, "from": tr.old.name, "to": tr.new.name, "reason": tr.reason}
                            for tr in self.transitions],
            "rejected": ctrl.rejected(),
            "rx_counts": {st.value: n for st, n in ctrl.rx.counts().items() if n},
            "transport": self.reader.counts(),
            "dropped": self.reader.dropped(),
            "stamp_fallbacks": self.rxclock.fallbacks,
            "health": {"m_a": ctrl.health.m_a, "confidence": ctrl.health.confidence,
                       "degraded": ctrl.health.degraded, "samples": ctrl.health.samples, "held": ctrl.health.held,
                       "rejected": ctrl.health.rejected, "bounded": ctrl.health.bounded},
            "bank": {"members": len(ctrl.gains_file.bank), "active": ctrl.active_member,
                     "switches": ctrl.counts.member_switches, "supervisor_trips": ctrl.supervisor_trips,
                     "changes": [{"t": c.time, "from": c.old, "to": c.new, "reason": c.reason}
                                 for c in self.member_changes]},
            "vehicle_law": None if ctrl.law is None else {
                "file": ctrl.law.path, "hash": ctrl.law.content_hash, "acting": ctrl.law_acting,
                "cycles": ctrl.counts.law_cycles, "fallbacks": ctrl.counts.law_fallbacks,
                "changes": [{"t": c.time, "acting": c.acting, "reason": c.reason} for c in self.law_changes]},
            "send_drops": self.tx.drops,
            "send_deferred": self.tx.deferred,
            "bus_errors": self.send_errors.count + self.reader.errors,
            "first_send_error": self.send_errors.first,
            "gains_hash": ctrl.gains_file.content_hash,
            "gc_pending": gc_pending(),  # flat when nothing makes reference cycles (collection is off)
            "gaps": self.gaps.summary() if self.gaps is not None else None,  # what held the loop (qcar_rt.gapprobe)
            "cpu": self.cpu_stats(),
            "cycle_profile": None if self.profile is None else self.profile.summary(),
            "memory": memory_kb(),
        }

    def cpu_stats(self) -> dict[str, Any]:
        """CPU the service took over its loop's span: the loop thread's per cycle (µs) and, as shares of one
        CPU's wall-clock time, the loop thread's and the whole process's (every thread: housekeeping, telemetry,
        the bus log). ``process_us_per_cycle`` is the figure /proc gives from outside, divided by the cycles."""
        t0, c0, t1, c1 = self._span
        if self.gaps is None or not math.isfinite(t0):
            return {}
        if not math.isfinite(t1):  # still running (a stats read mid-run)
            t1, c1 = time.monotonic(), process_cpu_s()
        wall = max(t1 - t0, 1e-9)
        per_cycle = self.gaps.cpu_summary()
        return {"loop_us_per_cycle": per_cycle,
                "loop_share": per_cycle["total_s"] / wall,
                "process_share": (c1 - c0) / wall,
                "process_us_per_cycle": (c1 - c0) / max(self.cycles, 1) * 1e6,
                "wall_s": wall}
