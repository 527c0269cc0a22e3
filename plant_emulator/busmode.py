"""Bus mode: the emulator as a peer ECU on a python-can bus.

Real time (default): every period (absolute deadlines on CLOCK_MONOTONIC) the plant
advances the physics to the tick and sends the STATE frame; MASS and PLANT_STATUS go
out at their own periods. A late tick skips the missed state frames (counted) but the
physics still covers every frame.

The tick's critical path (wake-up to STATE sent, ``frame_work_us``) is kept short:

* frames are taken off the bus *between* ticks, as they arrive (the plant waits on
  the socket until :data:`qcar_rt.deadline.RX_GUARD_S` before the deadline, then sleeps to it): E2E
  check and actuator command happen then, stamped with their receive time capped at
  the coming tick, exactly as if the tick had read them. At the tick only what came
  in the guard window is left to read;
* the STATE goes out first; MASS, PLANT_STATUS, the telemetry row and the next
  chunk's build stages follow it in the frame's slack.

Buses without a file descriptor to wait on (python-can ``virtual``) read everything
at the tick, as before.

Lock-step (``lockstep=True``): after each STATE frame the plant waits for the force
frame that echoes its counter and stamps it at the state's time plus
``lockstep_latency``; simulated time no longer follows the wall clock, so runs are
deterministic and as fast as the peer answers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from can_db import (
    COUNTER_MODULO,
    Corner,
    CtrlStatus,
    E2EReceiver,
    E2EStatus,
    E2ETransmitter,
    ForceCommand,
    Kind,
    MassFrame,
    Node,
    PlantStatus,
    SignalRangeError,
    StateFrame,
    cycle_time_s,
)
from can_db.bus import BusReader, LatestSender, Prepared
from can_db.frames import warm
from plant_emulator.physics import tire_load_ratio
from plant_emulator.scenario import Scenario
from plant_emulator.sim import QuarterCarSim
from qcar_rt.clock import now_ns
from qcar_rt.deadline import OVERRUN_EVENTS_KEPT, DeadlineLoop
from qcar_rt.errortally import ErrorTally
from qcar_rt.rtsetup import leave_loop_priority
from qcar_rt.stats import Histogram, json_safe
from telemetry.schema import TruthRow

if TYPE_CHECKING:
    from can_db.buslog import BusLog
    from telemetry.publisher import Telemetry

#: Share of a period the real-time loop may spend on chunk-build stages after each STATE (at least one stage
#: runs; a stage is ~0.1 ms here, so at 1 kHz that is one or two a frame, at 200 Hz up to ten).
PREPARE_BUDGET = 0.2
#: Largest command age the PLANT_STATUS frame can carry (s); larger ages are sent as this.
CMD_AGE_FIELD_MAX = 0.255


@dataclass(frozen=True)
class BusOptions:
    corner: Corner = Corner.FL
    lockstep: bool = False
    lockstep_wait: float = 2.0  # wall seconds to wait for each answer in lock-step
    lockstep_latency: float = 0.0  # simulated transport latency of an answer, s
    slow_s: float = 0.0  # busy-wait this long every frame (bench self-test: a plant that cannot keep time)


class BusPlant:
    """Runs a scenario on ``bus``; :meth:`run` returns the summary dict."""

    def __init__(self, scenario: Scenario, bus: can.BusABC, options: BusOptions,
                 progress: Callable[[str], None] | None = None, telemetry: Telemetry | None = None,
                 fd: bool = False) -> None:
        self.sc = scenario
        self.telemetry = telemetry
        self.bus = bus
        self.opt = options
        self.progress = progress
        self.sim = QuarterCarSim(scenario.setup, lanes=1)
        c = options.corner
        self.fid = Kind.FORCE_CMD.frame_id(c)
        self.tx = LatestSender(bus, fd)  # fd: CAN FD frames (can_db.bus, framing)
        self.reader = BusReader(bus, fd=fd)
        self.nonfinite_cmds = 0
        self.sent = {Kind.STATE.name: 0, Kind.MASS.name: 0, Kind.PLANT_STATUS.name: 0}
        self.unencodable = 0
        self.cmd_age_max = 0.0
        self.ctrl_modes: list[str] = []
        self.answer_latency = Histogram()
        self._state_sent_at: list[float | None] = [None] * COUNTER_MODULO
        #: every frame read and sent, to a file (``--log-bus``; :class:`can_db.buslog.BusLog`)
        self.bus_log: BusLog | None = None
        self._tick_deadline_ns: int | None = None  # real time: the current tick's deadline
        self.e2e = E2ETransmitter(Node.PLANT, c)
        #: the real-time loop's deadlines, overruns and receive clock (qcar_rt.deadline)
        self.clock = DeadlineLoop(scenario.setup.period, scenario.setup.frames, overrun_events_kept=OVERRUN_EVENTS_KEPT,
                                  progress=progress)
        self._ahead = False
        self._state: Prepared | None = None
        self._prepare_ns = 0
        self.frame_work = Histogram()  # wake-up to STATE sent: read, E2E, physics, send (the critical path)
        self.slack_work = Histogram()  # after the STATE: the chunk-build stages
        self.lockstep_missed = 0
        self.lockstep_ticks = 0
        self.frames_ahead = 0  # real time: frames advanced before their tick (sim.next_frame_determined)
        p = scenario.setup.period
        self.mass_every = max(1, round(cycle_time_s(Kind.MASS) / p))  # the periods are the DBC's
        self.status_every = max(1, round(cycle_time_s(Kind.PLANT_STATUS) / p))
        self.rx: E2EReceiver | None = None
        self.send_errors = ErrorTally()

    # --- frames -----------------------------------------------------------------

    def _send_failed(self, exc: Exception) -> None:
        """A failed send: counted, and the first one's reason said once (the run goes on)."""
        first = self.send_errors.note(exc)
        if first is not None and self.progress:
            self.progress(f"a send failed ({first}); later failures are counted in bus_errors")

    def _send(self, kind: Kind, frame: Any) -> None:
        try:
            fid, payload = self.e2e.encode(frame)
        except SignalRangeError:
            self.unencodable += 1  # e.g. a state beyond the DBC range: the sensor is out of range
            return
        self._write(kind, self.tx.prepare(fid, payload))

    def _write(self, kind: Kind, frame: Prepared) -> bool:
        try:
            self.tx.send_prepared(frame)
        except (can.CanError, OSError) as exc:
            self._send_failed(exc)
            return False
        self.sent[kind.name] += 1
        if self.bus_log is not None:
            self.bus_log.tx(frame.frame_id, frame.payload)
        return True

    def _advance(self) -> None:
        """One physics frame, and its frame-end sample to telemetry (the same samples as the metrics)."""
        self.sim.advance()
        self._telemetry_row()

    def _telemetry_row(self) -> None:
        """The frame-end sample of the last frame advanced, to telemetry (if on)."""
        tel = self.telemetry
        if tel is None:
            return
        t = self.sim.t
        sim, v = self.sim, self.sc.setup.vehicle
        x = sim.x[:, 0]
        zr = float(self.sc.setup.road.displacement(np.array([t]))[0, 0])
        tel.append("truth", TruthRow(
            t=t, mono=time.monotonic(), x1=x[0], x2=x[1], x3=x[2], x4=x[3], accel=sim.accel[0],
            stroke_ratio=x[0] / v.zmax, tire_ratio=float(tire_load_ratio(v, x, sim.ms, sim.mu)),
            applied_force=sim.force[0], m_a=sim.fault_now, delay=sim.delay_now, zr=zr,
            cmd_timeout=sim.actuator.timed_out))

    def _send_tick(self, k: int, t: float) -> None:
        self._send_state(self._prepare_state(), t)
        self._send_others(k, t)

    def _prepare_state(self) -> Prepared | None:
        """The STATE frame of the current state, built for sending (its E2E counter taken); None if unencodable."""
        x = self.sim.x[:, 0]
        try:
            fid, payload = self.e2e.encode(StateFrame(float(x[0]), float(x[1]), float(x[2]), float(x[3])))
        except SignalRangeError:
            self.unencodable += 1  # e.g. a state beyond the DBC range: the sensor is out of range
            return None
        return self.tx.prepare(fid, payload)

    def _send_state(self, state: Prepared | None, t: float) -> None:
        """Send a STATE :meth:`_prepare_state` built, and note when it left (for the answer latency)."""
        if state is None:
            return
        if not self._write(Kind.STATE, state):
            return
        # when the STATE left, on the simulated time line: the answer latency is then the bus round trip,
        # not the frame's own work before the send (in lock-step simulated time stands still meanwhile)
        tick = self._tick_deadline_ns
        idx = (self.e2e.next_counter(Kind.STATE) - 1) % COUNTER_MODULO
        self._state_sent_at[idx] = t if tick is None else t + (now_ns() - tick) / 1e9

    def _send_others(self, k: int, t: float) -> None:
        """The frame's MASS and PLANT_STATUS frames (when due), after its STATE."""
        if k % self.mass_every == 0:
            self._send(Kind.MASS, MassFrame(self.sim.ms, self.sim.mu))
        if k % self.status_every == 0:
            act = self.sim.actuator
            age = act.cmd_age(t)
            self._send(Kind.PLANT_STATUS, PlantStatus(
                applied_force=float(self.sim.force[0]), fault_gain=self.sim.fault_now,
                delay=self.sim.delay_now, cmd_age=min(age, CMD_AGE_FIELD_MAX), cmd_timeout=act.timed_out))

    def _receiver(self) -> E2EReceiver:
        """E2E receiver for the controller's frames (the DBC's QCAR_PLANT receivers)."""
        return E2EReceiver.for_node(Node.PLANT, self.opt.corner, t0=0.0, period=self.sc.setup.period)

    def _read(self) -> list[can.Message]:
        """Frames waiting on the bus (bad ones dropped and counted); a failing bus is counted, not fatal."""
        msgs, note = self.reader.read_frames()
        if note is not None and self.progress:
            self.progress(note[1])
        if self.bus_log is not None:
            for m in msgs:
                self.bus_log.rx(m)
        return msgs

    def _accept(self, msg: can.Message, t: float) -> ForceCommand | None:
        """E2E-check one received frame at simulated time ``t``; the force command if valid."""
        assert self.rx is not None
        got = self.rx.check(msg.arbitration_id, bytes(msg.data), t)
        if got.status is not E2EStatus.OK:
            return None
        if isinstance(got.value, CtrlStatus):
            name = got.value.mode.name
            if not self.ctrl_modes or self.ctrl_modes[-1] != name:
                self.ctrl_modes.append(name)
            return None
        return got.value if isinstance(got.value, ForceCommand) else None

    def _apply(self, cmd: ForceCommand, t_rx: float) -> None:
        if not math.isfinite(cmd.force):  # never drive the physics with NaN/inf, whatever decoded it
            self.nonfinite_cmds += 1
            return
        act = self.sim.actuator
        last = act.line.last_time
        t_rx = t_rx if last is None else max(t_rx, last)
        act.command(t_rx, cmd.force)
        sent = self._state_sent_at[cmd.state_counter]
        if sent is not None and 0 <= t_rx - sent < 0.5:
            # the first command that carries the state's counter answers it; a later one (a cycle that
            # found no newer state repeats the counter) answers nothing new and would count a period more
            self._state_sent_at[cmd.state_counter] = None
            self.answer_latency.add(t_rx - sent)

    def _track_age(self, t: float) -> None:
        act = self.sim.actuator
        if act.received:
            self.cmd_age_max = max(self.cmd_age_max, act.cmd_age(t))

    # --- loops --------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool] = lambda: False) -> dict[str, Any]:
        wall0 = time.monotonic()
        (self._run_lockstep if self.opt.lockstep else self._run_realtime)(should_stop)
        leave_loop_priority()  # the summary below is no real-time work: it yields to the loops still running
        return self.summary(time.monotonic() - wall0)

    def _run_realtime(self, should_stop: Callable[[], bool]) -> None:
        s = self.sc.setup
        QuarterCarSim(s, lanes=1).advance()  # first-call costs (imports, caches) off the clock
        warm([k.frame_id(self.opt.corner) for k in Kind])  # the layouts too: tick 0 sent its first frames 6-11 ms late
        self.rx = self._receiver()
        self._prepare_ns = round(PREPARE_BUDGET * self.clock.period_ns)
        k = self.clock.run(self, should_stop)
        while self.sim.k < min(k, s.frames):
            self._advance()

    # the tick loop's hooks (qcar_rt.deadline.TickHooks), on the loop thread

    def wait_rx(self, timeout_s: float) -> bool:
        """Frames are taken as they arrive where the bus has a descriptor to wait on (else all at the tick)."""
        return self.reader.wait_frame(timeout_s)

    def on_rx(self, k: int) -> None:
        """Read what is waiting and pass each valid command to the actuator, stamped at most tick ``k``'s time."""
        msgs = self._read()
        for msg, t_rx in self.clock.stamped(msgs, time.monotonic(), k * self.sc.setup.period):
            cmd = self._accept(msg, t_rx)
            if cmd is not None:
                self._apply(cmd, t_rx)

    def before_sleep(self, k: int) -> None:
        """The frame ahead of its tick when no command still to come can change it (the physics are the same)."""
        sim = self.sim
        self._ahead = self.reader.can_wait and sim.k == k - 1 and sim.next_frame_determined()
        self._state = None
        if self._ahead:
            sim.advance()
            self._state = self._prepare_state()
            self.frames_ahead += 1

    def on_tick(self, k: int, woke: int) -> None:
        """Tick ``k``: the STATE first, then what came in the guard window, the other frames, the telemetry row
        and the next chunk's build stages within :data:`PREPARE_BUDGET` of a period."""
        sim, t_k = self.sim, k * self.sc.setup.period
        assert self.rx is not None
        self._tick_deadline_ns = self.clock.deadline(k)
        state = self._state
        if not self._ahead:
            self.on_rx(k)
            self.rx.poll(t_k)
            while sim.k < k - 1:  # frames an overrun skipped: their telemetry rows inline
                self._advance()
            if sim.k < k:
                sim.advance()
            state = self._prepare_state()
        slow = self.opt.slow_s
        if slow > 0.0:
            end = time.perf_counter() + slow
            while time.perf_counter() < end:
                pass
        self._send_state(state, t_k)
        sent = now_ns()
        if self._ahead:
            self.on_rx(k)
            self.rx.poll(t_k)
        self._send_others(k, t_k)
        if k:
            self._telemetry_row()
        self._track_age(t_k)
        budget_end = sent + self._prepare_ns
        while sim.prepare() and now_ns() < budget_end:
            pass
        self.frame_work.add((sent - woke) / 1e9)
        self.slack_work.add((now_ns() - sent) / 1e9)

    def _run_lockstep(self, should_stop: Callable[[], bool]) -> None:
        s = self.sc.setup
        self.rx = self._receiver()
        for k in range(s.frames + 1):
            if should_stop():
                break
            if k:
                self._advance()
            t_k = k * s.period
            self.rx.poll(t_k)
            self._track_age(t_k)
            expect = self.e2e.next_counter(Kind.STATE)
            self._send_tick(k, t_k)
            self.lockstep_ticks += 1
            if k == s.frames:
                break
            end = time.monotonic() + self.opt.lockstep_wait
            answered = False
            while not answered:
                left = end - time.monotonic()
                if left <= 0:
                    self.lockstep_missed += 1
                    break
                try:
                    msg = self.bus.recv(timeout=left)
                except (can.CanError, OSError):
                    self.reader.errors += 1
                    time.sleep(min(left, 0.01))
                    continue
                if msg is None:
                    continue
                if self.bus_log is not None:
                    self.bus_log.rx(msg)
                cmd = self._accept(msg, t_k)
                if cmd is not None and cmd.state_counter == expect:
                    self._apply(cmd, t_k + self.opt.lockstep_latency)
                    answered = True

    # --- report -------------------------------------------------------------------

    def summary(self, wall_s: float) -> dict[str, Any]:
        assert self.rx is not None
        counts = self.rx.counts(self.fid)
        s = self.sc.setup
        act = self.sim.actuator
        sim_s = self.sim.k * s.period
        out: dict[str, Any] = {
            "scenario": self.sc.name,
            "mode": "lockstep" if self.opt.lockstep else "realtime",
            "corner": self.opt.corner.name,
            "rate_hz": 1.0 / s.period,
            "kernel": self.sim.kernel,
            "sim_s": sim_s,
            "wall_s": wall_s,
            "metrics": self.sim.metrics.lane(0),
            "frames": {
                "sent": dict(self.sent),
                "received_ok": counts[E2EStatus.OK],
                "rejected": {st.value: n for st, n in counts.items() if st not in (E2EStatus.OK, E2EStatus.TIMEOUT)
                             and n},
                "timeouts": counts[E2EStatus.TIMEOUT],
                "unencodable": self.unencodable,
                "send_drops": self.tx.drops,
                "send_deferred": self.tx.deferred,
                "bus_errors": self.send_errors.count + self.reader.errors, "first_send_error": self.send_errors.first,
                "nonfinite_cmds": self.nonfinite_cmds,
                "transport": self.reader.counts(),
            },
            "cmd_age_max_s": self.cmd_age_max if act.received else None,
            "cmd_timeouts": act.timeouts,
            "force_limited_samples": act.limited_samples,
            "answer_latency_us": self.answer_latency.summary(1e6),
            "controller_modes": self.ctrl_modes,
        }
        if self.opt.lockstep:
            out["ticks"] = self.lockstep_ticks
            out["lockstep_missed"] = self.lockstep_missed
        else:
            out.update(self.clock.summary(self.sim.k + 1))
            out["frames_ahead"] = self.frames_ahead
            out["late_chunks"] = self.sim.late_chunks  # chunk builds the slack did not finish (see sim.prepare)
            out["frame_work_us"] = self.frame_work.summary(1e6)
            out["slack_work_us"] = self.slack_work.summary(1e6)
        clean: dict[str, Any] = json_safe(out)
        return clean
