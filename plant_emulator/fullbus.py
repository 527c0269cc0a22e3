"""The full vehicle as a peer on a python-can bus: one plant, four corners, four controllers.

``qcar-plant run --vehicle full``. Each frame the plant sends every corner's STATE (its
quarter-car state), MASS and PLANT_STATUS at their periods, reads the four FORCE_CMDs
as they arrive, and advances the 7-DOF physics with the kernel frame the offline loop
uses (:func:`plant_emulator._jit_full.frame`). The frames are CAN FD by default: the
four-corner bus budget (``docs/full-vehicle.md``).

Real time: absolute deadlines; between ticks the plant waits on the socket and stamps
each command with its receive time (capped at the coming tick), as the quarter car's
plant does. At tick k it advances frame k - 1 with every command received so far, then
sends the STATEs of t_k. An overrun skips STATE frames (counted) but the physics covers
every frame. Lock-step: after each tick's STATEs the plant waits for the four answers
and stamps them at the state's time, so the run is deterministic and matches the
offline loop (:func:`plant_emulator.fullcar.simulate`) up to the frames' quantisation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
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
from can_db.bus import BusReader, LatestSender
from can_db.database import split_frame_id
from can_db.frames import warm
from plant_emulator.busmode import CMD_AGE_FIELD_MAX
from plant_emulator.fullcar import FullResult, FullScenario, KernelInputs, _jit
from qcar_model.fullcar import CORNERS, FullVehicle
from qcar_rt.clock import now_ns
from qcar_rt.deadline import OVERRUN_EVENTS_KEPT, DeadlineLoop
from qcar_rt.errortally import ErrorTally
from qcar_rt.rtsetup import leave_loop_priority
from qcar_rt.stats import Histogram, json_safe
from telemetry.schema import TruthRow

if TYPE_CHECKING:
    from telemetry.publisher import Telemetry

class FullBusPlant:
    """Runs a :class:`FullScenario` on ``bus``; :meth:`run` returns the summary dict."""

    def __init__(self, sc: FullScenario, vehicle: FullVehicle, bus: can.BusABC, period: float = 1e-3,
                 nsub: int = 2, fd: bool = True, lockstep: bool = False, lockstep_wait: float = 2.0,
                 progress: Callable[[str], None] | None = None,
                 telemetry: dict[str, Telemetry] | None = None) -> None:
        self.sc, self.vehicle, self.bus = sc, vehicle, bus
        #: one publisher per corner (qcar/<vehicle>/<corner>/plant/truth), a row per frame and corner
        self.telemetry = telemetry or {}
        self.period, self.nsub, self.lockstep, self.lockstep_wait = period, nsub, lockstep, lockstep_wait
        self.progress = progress
        self.jit = _jit()
        self.acts = sc.corner_actuators()
        self.kin = KernelInputs.of(vehicle, self.acts)
        self.frames = round(sc.duration / period)
        self.w = sc.roads(vehicle, period / nsub)
        self.tx = LatestSender(bus, fd)
        self.reader = BusReader(bus, fd=fd)
        self.e2e = [E2ETransmitter(Node.PLANT, Corner(c)) for c in range(4)]
        self.rx = [E2EReceiver.for_node(Node.PLANT, Corner(c), t0=0.0, period=period) for c in range(4)]
        cap = 2 * self.frames + 64
        self.ht = np.zeros((4, cap))
        self.hu = np.zeros((4, cap))
        self.hn = np.zeros(4, dtype=np.int64)
        self.hcur = np.full(4, -1, dtype=np.int64)
        self.fcur = np.zeros(4, dtype=np.int64)
        self.lag = np.zeros(4)
        self.f3 = np.zeros((3, 4))
        self.limited = np.zeros(4)
        self.s = np.zeros(18)
        self.k = 0  # frames advanced
        self.body = np.zeros((self.frames, 3))
        self.corner = np.zeros((self.frames, 4, 3))
        self.xq = np.zeros((4, 4))
        self.acc = np.zeros(3)
        self.cout = np.zeros((4, 3))
        self.masses = [(float(vehicle.static_sprung_loads()[c] / vehicle.g), float(vehicle.per_corner("mu")[c]))
                       for c in range(4)]
        self.sent = {k: 0 for k in (Kind.STATE.name, Kind.MASS.name, Kind.PLANT_STATUS.name)}
        self.unencodable = self.nonfinite = self.history_full = 0
        self.send_errors = ErrorTally()
        self.cmd_timeouts = [0] * 4
        #: (corner, last command's stamp, when the timeout was found) on the monotonic line (real time), for a
        #: soak to judge each beside the stall witness
        self.cmd_timeout_events: list[tuple[str, float, float]] = []
        self._end_mono = 0.0  # monotonic time the real-time loop ended (just after its last STATEs)
        self._timed_out = [False] * 4
        self.ctrl_modes: list[list[str]] = [[] for _ in range(4)]
        self.answer_latency = [Histogram() for _ in range(4)]
        self._sent_at: list[list[float | None]] = [[None] * COUNTER_MODULO for _ in range(4)]
        self.frame_work = Histogram()
        #: the real-time loop's deadlines, overruns and receive clock (qcar_rt.deadline)
        self.clock = DeadlineLoop(period, self.frames, overrun_events_kept=OVERRUN_EVENTS_KEPT, progress=progress)
        self.lockstep_missed = 0
        self.lockstep_ticks = 0
        self.mass_every = max(1, round(cycle_time_s(Kind.MASS) / period))  # the periods are the DBC's
        self.status_every = max(1, round(cycle_time_s(Kind.PLANT_STATUS) / period))
        self._tick_ns: int | None = None

    # --- frames ---------------------------------------------------------------------

    def _send_failed(self, exc: Exception) -> None:
        """A failed send: counted, and the first one's reason said once (the run goes on)."""
        first = self.send_errors.note(exc)
        if first is not None and self.progress:
            self.progress(f"a send failed ({first}); later failures are counted in bus_errors")

    def _send(self, c: int, kind: Kind, frame: Any) -> bool:
        try:
            fid, payload = self.e2e[c].encode(frame)
        except SignalRangeError:
            self.unencodable += 1
            return False
        try:
            self.tx.send(fid, payload)
        except (can.CanError, OSError) as exc:
            self._send_failed(exc)
            return False
        self.sent[kind.name] += 1
        return True

    def _send_tick(self, k: int, t: float) -> None:
        """The four STATEs of t_k (first), then MASS and PLANT_STATUS when due."""
        self.jit.outputs(self.s, self.f3[2], self.kin.P, self.kin.par, self.vehicle.zmax, self.kin.static_tyre,
                         self.acc, self.cout, self.xq)
        for c in range(4):
            x = self.xq[c]
            if self._send(c, Kind.STATE, StateFrame(float(x[0]), float(x[1]), float(x[2]), float(x[3]))):
                idx = (self.e2e[c].next_counter(Kind.STATE) - 1) % COUNTER_MODULO
                tick = self._tick_ns
                self._sent_at[c][idx] = t if tick is None else t + (now_ns() - tick) / 1e9
        if k % self.mass_every == 0:
            for c in range(4):
                self._send(c, Kind.MASS, MassFrame(*self.masses[c]))
        if k % self.status_every == 0:
            for c in range(4):
                n = int(self.hn[c])
                age = t - self.ht[c, n - 1] if n else CMD_AGE_FIELD_MAX
                j = int(self.fcur[c])
                self._send(c, Kind.PLANT_STATUS, PlantStatus(
                    applied_force=float(self.f3[2, c]), fault_gain=float(self.kin.fg[c, j]),
                    delay=float(self.kin.delay[c]), cmd_age=min(max(age, 0.0), CMD_AGE_FIELD_MAX),
                    cmd_timeout=self._timed_out[c]))

    def _accept(self, msg: can.Message, t: float) -> tuple[int, ForceCommand] | None:
        """E2E-check one frame at simulated time ``t``: (corner, command) if it is a valid FORCE_CMD."""
        where = split_frame_id(msg.arbitration_id)
        if where is None:
            return None
        c = int(where[1])
        got = self.rx[c].check(msg.arbitration_id, bytes(msg.data), t)
        if got.status is not E2EStatus.OK:
            return None
        if isinstance(got.value, CtrlStatus):
            modes = self.ctrl_modes[c]
            if not modes or modes[-1] != got.value.mode.name:
                modes.append(got.value.mode.name)
            return None
        return (c, got.value) if isinstance(got.value, ForceCommand) else None

    def _command(self, c: int, t: float, force: float) -> None:
        n = int(self.hn[c])
        if n >= self.ht.shape[1]:
            self.history_full += 1
            return
        self.ht[c, n] = t if n == 0 else max(t, self.ht[c, n - 1])
        self.hu[c, n] = force
        self.hn[c] = n + 1

    def _apply(self, c: int, cmd: ForceCommand, t_rx: float) -> None:
        if not math.isfinite(cmd.force):
            self.nonfinite += 1
            return
        self._command(c, t_rx, cmd.force)
        self._timed_out[c] = False
        sent = self._sent_at[c][cmd.state_counter]
        if sent is not None and 0 <= t_rx - sent < 0.5:
            self._sent_at[c][cmd.state_counter] = None
            self.answer_latency[c].add(t_rx - sent)

    def _watch_timeouts(self, t: float) -> None:
        """A corner without a valid command for ``cmd_timeout`` gets zero force (one timeout per spell)."""
        for c in range(4):
            n = int(self.hn[c])
            if n and not self._timed_out[c] and t - self.ht[c, n - 1] > self.sc.cmd_timeout:
                self._timed_out[c] = True
                self.cmd_timeouts[c] += 1
                if len(self.cmd_timeout_events) < OVERRUN_EVENTS_KEPT:
                    self.cmd_timeout_events.append((CORNERS[c], self.clock.t0_mono + float(self.ht[c, n - 1]),
                                                    self.clock.t0_mono + t))
                self._command(c, t, 0.0)

    def _advance(self) -> None:
        """Frame ``self.k`` (t_k to t_k+1) with the commands received so far; its frame-end figures."""
        k = self.k
        if k >= self.frames:
            return
        kin = self.kin
        self.jit.frame(k, self.period, self.nsub, self.s, kin.P, kin.par, self.ht, self.hu, self.hn, self.hcur,
                       kin.delay, self.lag, kin.lag_tau, kin.limit, kin.ft, kin.fg, self.fcur,
                       self.w[k * self.nsub:(k + 1) * self.nsub], self.f3, self.limited)
        self.jit.outputs(self.s, self.f3[2], kin.P, kin.par, self.vehicle.zmax, kin.static_tyre,
                         self.body[k], self.corner[k], self.xq)
        self.k += 1
        if self.telemetry:
            self._telemetry_rows(k)

    def _telemetry_rows(self, k: int) -> None:
        """Frame k's end, one truth row per corner: its quarter-car state, its body's vertical acceleration."""
        t, mono = (k + 1) * self.period, time.monotonic()
        acc, P, cout = self.body[k], self.kin.P, self.corner[k]
        for c, name in enumerate(CORNERS):
            tel = self.telemetry.get(name)
            if tel is None:
                continue
            x = self.xq[c]
            tel.append("truth", TruthRow(
                t=t, mono=mono, x1=float(x[0]), x2=float(x[1]), x3=float(x[2]), x4=float(x[3]),
                accel=float(acc[0] + P[c, 1] * acc[1] + P[c, 2] * acc[2]), stroke_ratio=float(cout[c, 0]),
                tire_ratio=float(cout[c, 1]), applied_force=float(cout[c, 2]),
                m_a=float(self.kin.fg[c, int(self.fcur[c])]), delay=float(self.kin.delay[c]),
                zr=float(self.s[14 + c]), cmd_timeout=self._timed_out[c]))

    def _warm_kernels(self) -> None:
        """Load the kernels' machine code before the clock starts (the first call takes ~0.3 s here)."""
        kin = self.kin
        s, f3, lim = self.s.copy(), self.f3.copy(), self.limited.copy()
        ht, hu, hn, hcur = self.ht[:, :1].copy(), self.hu[:, :1].copy(), np.zeros(4, dtype=np.int64), self.hcur.copy()
        self.jit.frame(0, self.period, self.nsub, s, kin.P, kin.par, ht, hu, hn, hcur, kin.delay, self.lag.copy(),
                       kin.lag_tau, kin.limit, kin.ft, kin.fg, self.fcur.copy(), self.w[:self.nsub], f3, lim)
        self.jit.outputs(s, f3[2], kin.P, kin.par, self.vehicle.zmax, kin.static_tyre, self.acc.copy(),
                         self.cout.copy(), self.xq.copy())

    def _read(self) -> list[can.Message]:
        msgs, note = self.reader.read_frames()
        if note is not None and self.progress:
            self.progress(note[1])
        return msgs

    # --- loops ----------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool] = lambda: False) -> dict[str, Any]:
        wall0 = time.monotonic()
        warm([k.frame_id(Corner(c)) for k in Kind for c in range(4)])
        self._warm_kernels()
        (self._run_lockstep if self.lockstep else self._run_realtime)(should_stop)
        leave_loop_priority()  # the summary below is no real-time work: it yields to the loops still running
        return self.summary(time.monotonic() - wall0)

    def _run_realtime(self, should_stop: Callable[[], bool]) -> None:
        k = self.clock.run(self, should_stop)
        self._end_mono = time.monotonic()
        while self.k < min(k, self.frames):
            self._advance()

    # the tick loop's hooks (qcar_rt.deadline.TickHooks), on the loop thread

    def wait_rx(self, timeout_s: float) -> bool:
        return self.reader.wait_frame(timeout_s)

    def on_rx(self, k: int) -> None:
        """Read what is waiting; each valid command goes to its corner, stamped at most tick ``k``'s time."""
        msgs = self._read()
        for msg, t_rx in self.clock.stamped(msgs, time.monotonic(), k * self.period):
            got = self._accept(msg, t_rx)
            if got is not None:
                self._apply(got[0], got[1], t_rx)

    def before_sleep(self, k: int) -> None:
        pass

    def on_tick(self, k: int, woke: int) -> None:
        """Tick ``k``: every frame up to t_k advanced (an overrun's too), then the STATEs of t_k."""
        t_k = k * self.period
        self._tick_ns = self.clock.deadline(k)
        self.on_rx(k)
        for rx in self.rx:
            rx.poll(t_k)
        while self.k < k:
            self._watch_timeouts((self.k + 1) * self.period)
            self._advance()
        if k < self.frames:
            self._send_tick(k, t_k)
        self.frame_work.add((now_ns() - woke) / 1e9)

    def _run_lockstep(self, should_stop: Callable[[], bool]) -> None:
        for k in range(self.frames):
            if should_stop():
                break
            t_k = k * self.period
            for rx in self.rx:
                rx.poll(t_k)
            expect = [self.e2e[c].next_counter(Kind.STATE) for c in range(4)]
            self._send_tick(k, t_k)
            self.lockstep_ticks += 1
            answered = [False] * 4
            end = time.monotonic() + self.lockstep_wait
            while not all(answered):
                left = end - time.monotonic()
                if left <= 0:
                    self.lockstep_missed += answered.count(False)
                    break
                if self.reader.can_wait and not self.reader.wait(min(left, 0.05)):
                    continue
                for msg in self._read():
                    got = self._accept(msg, t_k)
                    if got is not None and got[1].state_counter == expect[got[0]] and not answered[got[0]]:
                        self._apply(got[0], got[1], t_k)
                        answered[got[0]] = True
                if not self.reader.can_wait:
                    time.sleep(0.0002)
            self._advance()

    # --- report ---------------------------------------------------------------------

    def result(self) -> FullResult:
        return FullResult(self.period, self.body[:self.k], self.corner[:self.k], self.limited.copy())

    def summary(self, wall_s: float) -> dict[str, Any]:
        corners = {}
        for c, name in enumerate(CORNERS):
            counts = self.rx[c].counts(Kind.FORCE_CMD.frame_id(Corner(c)))
            corners[name] = {
                "received_ok": counts[E2EStatus.OK],
                "rejected": {st.value: n for st, n in counts.items()
                             if st not in (E2EStatus.OK, E2EStatus.TIMEOUT) and n},
                "timeouts": counts[E2EStatus.TIMEOUT],
                "cmd_timeouts": self.cmd_timeouts[c],
                "force_limited_samples": int(self.limited[c]),
                "answer_latency_us": self.answer_latency[c].summary(1e6),
                "controller_modes": self.ctrl_modes[c],
                "m_a_end": float(self.kin.fg[c, int(self.fcur[c])]),
            }
        out: dict[str, Any] = {
            "vehicle": "full", "scenario": self.sc.name, "mode": "lockstep" if self.lockstep else "realtime",
            "rate_hz": 1.0 / self.period, "sim_s": self.k * self.period, "wall_s": wall_s,
            "scores": self.result().scores() if self.k else {},
            "corners": corners,
            "frames": {"sent": dict(self.sent), "unencodable": self.unencodable, "send_drops": self.tx.drops,
                       "send_deferred": self.tx.deferred, "bus_errors": self.send_errors.count + self.reader.errors,
                       "first_send_error": self.send_errors.first,
                       "nonfinite_cmds": self.nonfinite, "history_full": self.history_full,
                       "transport": self.reader.counts()},
            "cmd_timeouts": sum(self.cmd_timeouts),
            "cmd_timeout_events": self.cmd_timeout_events,
        }
        if self.lockstep:
            out["ticks"] = self.lockstep_ticks
            out["lockstep_missed"] = self.lockstep_missed
        else:
            out.update(self.clock.summary(self.k + 1))
            out.update(frame_work_us=self.frame_work.summary(1e6),
                       mono_span=[self.clock.t0_mono, self._end_mono])  # the frames' time span, CLOCK_MONOTONIC s
        clean: dict[str, Any] = json_safe(out)
        return clean
