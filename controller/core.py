"""The suspension controller with a ros2_control-style lifecycle.

The lifecycle state (:class:`Lifecycle`) is explicit and every transition is checked
(:class:`LifecycleError` otherwise):

* UNCONFIGURED → ``configure()`` → INACTIVE: take the gains, derive the ids the corner
  receives and sends (from the DBC), the timeouts and the E2E protection; the frames
  built from here on (status, zero force) are valid.
* INACTIVE → ``activate(time)`` → ACTIVE: reset the E2E receiver and the mode machine
  at ``time``; ``update`` may now run.
* ACTIVE → ``deactivate(time)`` → INACTIVE: the zero-force STOPPED command. From
  INACTIVE it gives that command too, so a service whose loop failed before it
  activated still ends on zero force.
* INACTIVE → ``configure()`` again is allowed (not from ACTIVE).

Lifecycle state and the controller *mode* (INIT, ACTIVE, DEGRADED, FAILSAFE, STOPPED,
what the bus sees) are different things: the mode machine runs inside ACTIVE.
:meth:`SuspensionController.update`
is the **only real-time method**: it takes the time, the measured period and the
frames read from the bus since the last cycle, and returns the frame to send. It does
no I/O, reads no clock and allocates little; the service loop around it does the bus
I/O and the timing.

Per cycle (eq. 11 with runtime assurance):

1. every received frame goes through the E2E receiver; only OK STATE / MASS values
   are kept (the newest of each);
2. the mode policy (:mod:`controller.modes`) decides ACTIVE / DEGRADED / FAILSAFE;
3. ACTIVE: h_i(xi) from the masses (clamped to the premise range of the gains file,
   counted), u = sum_j h_j K_j x; DEGRADED: the last command decays with
   :data:`~controller.modes.DECAY_TAU_S`; FAILSAFE / INIT: u = 0;
4. a non-finite u (huge gains, inf - inf) never reaches the bus: the cycle goes
   FAILSAFE with zero force, counted in ``nonfinite``, and ACTIVE needs a new run of
   valid states; |u| above the force limit is saturated and flagged (never silently);
5. a non-zero command from a state older than the delay bound d̄ the gains were
   certified for is flagged ``delay_exceeded`` (and counted);
6. the FORCE_CMD frame echoes the counter of the state it answers;
7. the actuator-health estimator (:mod:`controller.health`) takes each fresh state and
   each cycle's command; it reports (CTRL_HEALTH, :attr:`SuspensionController.health`);
8. with a **bank** file (:mod:`synth.bank`) the estimate picks the member that acts
   (:func:`controller.bank.select`; the file's own gains are the safe member) and the
   supervisor (:class:`controller.bank.Supervisor`) drops to the safe member at once
   when the loop contradicts the active one. A switch between members blends like a
   reload (below); a supervisor's drop does not (the old law may be diverging). Each
   switch is kept in :attr:`SuspensionController.member_change` for the service's
   journal. Without a bank the estimate does not act on the law.

**The vehicle law** (``law``, :mod:`qcar_model.vehiclegains`): the controller also takes
the other three corners' STATE frames (each through its own E2E channel), and while every
one of them is valid and from this tick, the one before or after (:data:`CROSS_TICKS_MAX`), its
command is its row of the 4 x 16 law on the four states side by side. It also takes the
other controllers' FORCE_CMD frames: the law acts only while each of them is fresh
(:data:`PEER_CMD_AGE_PERIODS`) and ACTIVE, because a corner whose controller stopped is
passive, outside the law's certificate. Otherwise, within the cycle, the command is the
law's decentralised fallback (its ``[fallback]``: each corner on its own STATE, certified
down to a stopped corner's m_a = 0), or in a file without one the corner's own design
(the gains file). It is flagged ``cross_stale`` in CTRL_HEALTH, and the change is kept in
:attr:`SuspensionController.law_change` for the journal (once when it falls back, once
when it returns). The return ramps over :data:`LAW_RAMP_S`.

Reloading gains (SIGHUP in the service): :meth:`SuspensionController.stage` (not
real-time, another thread) hands over a checked gains file; the next ``update``
switches to it between two cycles (one reference read per cycle when nothing is
staged). The switch is **bumpless**: for :data:`RELOAD_RAMP_S` the command is the old
law's plus the share j/N of the difference to the new law's at the same state (cycle
j of N), so the first command after the switch differs from the last one by at most
1/N of the gap between the two laws (plus what the state itself moved), and the new
law alone acts from cycle N on. A cycle that is not ACTIVE ends the blend: the law
does not act there, and ACTIVE always starts again from the new law.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import NamedTuple

from can_db import (
    Corner,
    CtrlHealth,
    CtrlInfo,
    CtrlStatus,
    E2EReceiver,
    E2ETransmitter,
    ForceCommand,
    Kind,
    Mode,
    Node,
    receive_ids,
    wrap_count,
)
from can_db.e2e import TIMEOUT_PERIODS, default_timeout, period_scale
from can_db.frames import COUNTER_MODULO, warm
from controller.bank import SAFE, Member, Supervisor, select
from controller.health import HealthEstimator
from controller.modes import DECAY_TAU_S, MASS_FAILSAFE_S, Inputs, next_mode, stale_after
from qcar_model.gainsfile import GainsFile
from qcar_model.membership import memberships
from qcar_model.pdc import pdc_force
from qcar_model.vehiclegains import VehicleGains
from qcar_rt.timing import RATE_MAX_HZ, RATE_MIN_HZ

#: Largest |force| the FORCE_CMD signal can carry (N); the configured limit must be below it.
FORCE_FIELD_MAX = 8191.75
DEFAULT_FORCE_LIMIT = 8000.0
#: Largest latency the CTRL_INFO frame can carry (s); larger values are sent as this.
LATENCY_FIELD_MAX = 0.065535
#: A gains switch blends the old law into the new one over this long (s; at least one cycle).
RELOAD_RAMP_S = 0.1
#: The vehicle law acts on another corner's STATE only if it is from the corner's own tick, the one before or the
#: one after (its E2E counter, which the plant advances once a tick on every corner: a corner's next STATE may be
#: read before this corner's own) and was received at most this many periods before the corner's own: the
#: certificate's d-bar allows one period of cross-corner age.
CROSS_TICKS_MAX = 1
CROSS_AGE_PERIODS = 2.0
#: ... and only while every other corner's controller is heard: its newest FORCE_CMD at most this many periods old
#: (the E2E timeout of a FORCE_CMD) and ACTIVE. A peer that stopped (killed, FAILSAFE, DEGRADED) leaves its
#: corner passive, which the law's certificate does not cover below the fault floor: the corner designs, each
#: certified alone, take over.
PEER_CMD_AGE_PERIODS = TIMEOUT_PERIODS
#: The corner design hands over to the vehicle law over this long (s); the way back is at once.
LAW_RAMP_S = 0.02


def _empty_ring(n: int) -> list[tuple[float, float, float, float] | None]:
    """``n`` cycles of membership history (None: not filled yet)."""
    return [None] * n


class ConfigError(ValueError):
    """Invalid controller parameters; the message names the parameter."""


class LifecycleError(RuntimeError):
    """A lifecycle method called in a state that does not allow it (names both)."""


class Lifecycle(enum.Enum):
    """Lifecycle state of :class:`SuspensionController` (ros2_control's primary states)."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"


@dataclass(frozen=True)
class ControllerParams:
    corner: Corner = Corner.FL
    rate: float = 1000.0
    force_limit: float = DEFAULT_FORCE_LIMIT
    #: The gains file's certificate was re-checked and holds (sent in CTRL_INFO ``certified``).
    certified: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and RATE_MIN_HZ <= self.rate <= RATE_MAX_HZ):
            raise ConfigError(f"rate must be in [{RATE_MIN_HZ:g}, {RATE_MAX_HZ:g}] Hz, got {self.rate!r}")
        if not (0 < self.force_limit <= FORCE_FIELD_MAX):
            raise ConfigError(f"force_limit must be in (0, {FORCE_FIELD_MAX}] N, got {self.force_limit!r}")

    @property
    def period(self) -> float:
        return 1.0 / self.rate


class Transition(NamedTuple):
    time: float
    old: Mode
    new: Mode
    reason: str


class MemberChange(NamedTuple):
    """A switch of the acting bank member (index or ``controller.bank.SAFE``)."""

    time: float
    old: int
    new: int
    reason: str


class LawChange(NamedTuple):
    """The vehicle law started or stopped acting (``acting``), and why."""

    time: float
    acting: bool
    reason: str


class Output(NamedTuple):
    """What one cycle produced: the frame to send and what it means.

    ``values`` are the FORCE_CMD's fields in :class:`~can_db.ForceCommand`'s order
    (force, mode, state counter, then the flags saturated, premise clamped, delay
    exceeded, stale, fallback, premise mismatch); :attr:`command` builds the typed frame
    from them, off the hot path.
    """

    frame_id: int
    payload: bytes
    values: tuple[float, Mode, int, bool, bool, bool, bool, bool, bool]
    state_rx: float | None  # receive time of the state this command answers, if it arrived this cycle
    transition: Transition | None

    @property
    def command(self) -> ForceCommand:
        return ForceCommand(*self.values)


@dataclass(slots=True)
class Counters:
    """What a controller counted since :meth:`SuspensionController.activate`: ``Service.stats`` reports them whole.

    Incremented on the real-time path (one attribute add each); a fresh set at each activation.
    """

    commands: int = 0  # FORCE_CMD frames built (the cycles' and deactivate's)
    active_cycles: int = 0  # cycles in ACTIVE
    mode_transitions: int = 0  # mode changes (CTRL_STATUS carries it modulo 256)
    premise_clamps: int = 0  # cycles whose masses lay outside the design's ranges (clamped to them)
    premise_mismatches: int = 0  # premise moves the membership history does not explain
    saturations: int = 0  # commands limited to the actuator's force limit
    delay_exceeded: int = 0  # cycles whose state was older than the certified delay bound
    nonfinite: int = 0  # non-finite forces computed (zero force sent)
    fallback_cycles: int = 0  # cycles on the fallback law (stale or inconsistent premises)
    member_switches: int = 0  # switches of the bank's acting member
    law_cycles: int = 0  # cycles the vehicle-level law acted
    law_fallbacks: int = 0  # times the vehicle-level law stopped acting


class SuspensionController:
    """PDC controller for one corner. See the module docstring for the lifecycle."""

    def __init__(self, gains: GainsFile, params: ControllerParams, law: VehicleGains | None = None) -> None:
        self.gains_file = gains
        self.params = params
        self.law = law
        self.mode = Mode.INIT
        self.lifecycle = Lifecycle.UNCONFIGURED
        #: gains handed over by :meth:`stage`, switched to at the start of the next cycle
        self.pending: tuple[GainsFile, ControllerParams] | None = None
        self.gains_switches = 0
        self._ramp_from: tuple[tuple[tuple[float, ...], ...], tuple[float, float, float, float]] | None = None
        self._ramp_i = self._ramp_n = 0

    # --- lifecycle (not real-time) -------------------------------------------------

    def _expect(self, method: str, *allowed: Lifecycle) -> None:
        if self.lifecycle not in allowed:
            raise LifecycleError(f"{method}() needs the controller {' or '.join(a.value for a in allowed)}; "
                                 f"it is {self.lifecycle.value}")

    def configure(self) -> None:
        """UNCONFIGURED or INACTIVE → INACTIVE: gains, ids, timeouts and E2E protection from the DBC."""
        self._expect("configure", Lifecycle.UNCONFIGURED, Lifecycle.INACTIVE)
        self._take_gains(self.gains_file)
        c = self.params.corner
        self.state_id = Kind.STATE.frame_id(c)
        self.mass_id = Kind.MASS.frame_id(c)
        self.receive_ids = receive_ids(Node.CTRL, c)
        self._period = self.params.period  # a property (1 / rate): read once, not per cycle
        self._law_row: tuple[float, ...] | None = None
        self._cross: dict[int, int] = {}  # STATE frame id -> corner index, the other three corners
        self._peers: dict[int, int] = {}  # FORCE_CMD frame id -> corner index, the other three controllers
        self._fb_row: tuple[float, ...] | None = None
        self._own = int(c)
        # the law's timing rules in seconds at this rate, once (read every cycle)
        self._cross_age = CROSS_AGE_PERIODS * self._period
        self._peer_age = PEER_CMD_AGE_PERIODS * self._period
        self._law_ramp_n = max(1, round(LAW_RAMP_S / self._period))
        if self.law is not None:
            own = self._own
            self._law_row = tuple(float(v) for v in self.law.K[own])
            if self.law.fallback is not None:  # the law's decentralised fallback: this corner's own block
                self._fb_row = tuple(float(v) for v in self.law.fallback.K[own, 4 * own:4 * own + 4])
            self._cross = {Kind.STATE.frame_id(o): int(o) for o in Corner if o is not c}
            self._peers = {Kind.FORCE_CMD.frame_id(o): int(o) for o in Corner if o is not c}
            self.receive_ids = (*self.receive_ids, *self._cross, *self._peers)
        self._stale_after = stale_after(self._period)
        self._limit = self.params.force_limit
        self.tx = E2ETransmitter(Node.CTRL, c)
        self._new_health()
        warm([*self.receive_ids, *(k.frame_id(c) for k in Kind)])  # layouts compiled now, not in the first cycle
        self._reset(0.0)  # status frames are consistent before the loop activates
        self.lifecycle = Lifecycle.INACTIVE

    def activate(self, time: float) -> None:
        """INACTIVE → ACTIVE at ``time``: a fresh E2E receiver and mode machine (mode INIT)."""
        self._expect("activate", Lifecycle.INACTIVE)
        self._reset(time)
        self.lifecycle = Lifecycle.ACTIVE

    def _reset(self, time: float) -> None:
        if self._cross:
            scale = period_scale(self._period)
            self.rx = E2EReceiver(self.receive_ids, time,
                                  {fid: default_timeout(fid, period_scale=scale) for fid in self.receive_ids})
        else:
            self.rx = E2EReceiver.for_node(Node.CTRL, self.params.corner, t0=time, period=self._period)
        # every corner's newest valid STATE (own included), its receive time and its E2E counter
        self._ys: list[tuple[float, float, float, float]] = [(0.0, 0.0, 0.0, 0.0)] * 4
        self._ys_t = [-math.inf] * 4
        self._ys_c = [0] * 4
        self._pc_t = [-math.inf] * 4  # each peer's newest FORCE_CMD: receive time, and whether it was ACTIVE
        self._pc_active = [False] * 4
        self._law_i = 0
        self.law_acting = False
        self.law_change: LawChange | None = None
        self.mode = Mode.INIT
        self._x: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._x_counter = 0
        self._x_t = -math.inf
        self._ms = self._mu = math.nan
        self._m_t = -math.inf
        self._streak = 0
        self.h: tuple[float, float, float, float] = (math.nan,) * 4
        self._u = 0.0
        self.counts = Counters()  # a fresh set each activation
        if hasattr(self, "health"):
            self.health.reset()
        self._active = SAFE
        self._since = -math.inf
        self._est_t = -math.inf
        self.member_change: MemberChange | None = None
        if getattr(self, "_members", ()):
            self._supervisor = Supervisor(self.gains_file.vehicle.zmax)
        ring: list[tuple[float, float, float, float] | None] = getattr(self, "_h_ring", [])
        self._h_ring = _empty_ring(len(ring))  # a fresh history: activate() must not compare across a gap

    def _new_health(self) -> None:
        v = self.gains_file.vehicle
        self.health = HealthEstimator(v.ks, v.cs, self.params.period, self._dbar)

    def _take_gains(self, g: GainsFile) -> None:
        self.gains_file = g
        self._K = tuple(tuple(float(v) for v in row) for row in g.gains)
        v = g.vehicle
        self._ranges = (v.ms_min, v.ms_max, v.mu_min, v.mu_max)
        self._dbar = g.design.dbar_s
        fb = g.fallback
        self._Kf = None if fb is None else tuple(float(x) for x in fb.gain[0])
        # scheduled gains: watch the memberships' change over tau = dbar + premise age (what delta bounds)
        self._delta = g.design.mismatch if g.design.variant == "scheduled" else None
        tau = self._dbar + (g.design.premise_age_s or 0.0)
        n = max(1, math.ceil(tau / self.params.period - 1e-9)) if self._delta is not None else 0
        self._h_ring = _empty_ring(n)
        self._h_k = 0
        self._members = tuple(Member(b.lo, b.hi, b.reach_lo, b.reach_hi) for b in g.bank)
        self._member_K = tuple(tuple(tuple(float(x) for x in b.gain[0]) for _ in range(4)) for b in g.bank)
        self._floor = g.design.fault_min
        self._active = SAFE
        self._since = -math.inf
        self._supervisor = Supervisor(v.zmax)

    def stage(self, gains: GainsFile, certified: bool) -> None:
        """Hand over a new gains file, already checked (not real-time; any thread).

        The next :meth:`update` switches to it, bumplessly (see the module docstring);
        ``pending`` is None again once it has. A file staged before the previous one
        was taken replaces it.
        """
        self.pending = (gains, replace(self.params, certified=certified))

    def _switch(self) -> None:
        staged = self.pending
        self.pending = None
        if staged is None:
            return
        gains, params = staged
        acting = self._K if self._active == SAFE else self._member_K[self._active]
        self._ramp_from = (acting, self._ranges)
        self._ramp_i, self._ramp_n = 0, max(1, round(RELOAD_RAMP_S / self._period))
        old_v, old_dbar = self.gains_file.vehicle, self._dbar
        self._take_gains(gains)
        self.params = params
        self.gains_switches += 1
        v = gains.vehicle
        if (v.ks, v.cs, self._dbar) != (old_v.ks, old_v.cs, old_dbar):  # another body equation: fit it anew
            self._new_health()

    def _blend(self, u_new: float) -> float:
        """The command in a switch's ramp: the old law's, plus the share j/N of the way to the new one's."""
        assert self._ramp_from is not None
        k_old, ranges_old = self._ramp_from
        u_old = pdc_force(memberships(self._ms, self._mu, *ranges_old).h, k_old, self._x)
        self._ramp_i += 1
        a = self._ramp_i / self._ramp_n
        if self._ramp_i >= self._ramp_n:
            self._ramp_from = None
        return u_old + a * (u_new - u_old)

    def deactivate(self, time: float) -> tuple[int, bytes]:
        """ACTIVE (or INACTIVE) → INACTIVE: the final command, zero force, mode STOPPED."""
        self._expect("deactivate", Lifecycle.ACTIVE, Lifecycle.INACTIVE)
        self.lifecycle = Lifecycle.INACTIVE
        self.mode = Mode.STOPPED
        self._u = 0.0
        return self._encode(ForceCommand(0.0, Mode.STOPPED, self._x_counter))

    # --- the real-time method ------------------------------------------------------

    def update(self, time: float, period: float, received: Iterable[tuple[int, bytes, float]]) -> Output:
        """One control cycle (REAL-TIME: no I/O, no clock reads).

        Parameters
        ----------
        time : float
            Now, s on the monotonic time line of the receive stamps.
        period : float
            Measured time since the previous cycle, s (used for the DEGRADED decay).
        received : iterable of (frame id, payload, receive time)
            Frames read from the bus since the last cycle, oldest first.

        Raises
        ------
        LifecycleError
            If the controller is not ACTIVE (one comparison per cycle).
        """
        if self.lifecycle is not Lifecycle.ACTIVE:
            self._expect("update", Lifecycle.ACTIVE)
        if self.pending is not None:  # gains staged by another thread: switch between two cycles
            self._switch()
        fresh_rx: float | None = None
        check = self.rx.check_values  # field values, no frame objects: the hot path's codec
        for fid, payload, t_rx in received:
            v = check(fid, payload, t_rx)
            if v is None:
                continue
            if fid == self.state_id:  # StateFrame's fields: x1..x4
                self._x = (v[0], v[1], v[2], v[3])
                self._x_counter = payload[1] & 0x0F
                self._x_t = fresh_rx = t_rx
            elif fid == self.mass_id:  # MassFrame's: ms, mu
                self._ms, self._mu, self._m_t = v[0], v[1], t_rx
            elif fid in self._cross:  # another corner's STATE, for the vehicle law
                j = self._cross[fid]
                self._ys[j] = (v[0], v[1], v[2], v[3])
                self._ys_t[j] = t_rx
                self._ys_c[j] = payload[1] & 0x0F
            elif fid in self._peers:  # another controller's command: is it there and ACTIVE?
                j = self._peers[fid]
                self._pc_t[j] = t_rx
                self._pc_active[j] = v[1] == Mode.ACTIVE
        self.rx.poll(time)
        fresh = fresh_rx is not None
        state_age = time - self._x_t
        # a run of valid states without a gap long enough to degrade; the loop may run
        # faster than the state stream, so a cycle without a new state does not end it
        if fresh:
            self._streak += 1
        elif state_age > self._stale_after:
            self._streak = 0
        mass_age = time - self._m_t
        decision = next_mode(self.mode, Inputs(fresh, state_age, mass_age, self._streak, self._Kf is not None),
                             self._period)
        transition = None
        if decision.mode is not self.mode:
            transition = Transition(time, self.mode, decision.mode, decision.reason)
            self.mode = decision.mode
            self.counts.mode_transitions += 1

        if fresh:  # the body equation at this state, with the commands of the cycles before (controller.health)
            ms_lo, ms_hi = self._ranges[0], self._ranges[1]
            ms = self._ms
            x = self._x
            if self.health.update(self._x_t, x[0], x[2], x[3],
                                  ms_lo if ms < ms_lo else (ms_hi if ms > ms_hi else ms)).excited:
                self._est_t = self._x_t
        clamped = saturated = late = fallback = mismatch = False
        if self.mode is Mode.ACTIVE:
            if mass_age > MASS_FAILSAFE_S and self._Kf is not None:  # masses unknown: the robust common gain
                kf, x = self._Kf, self._x
                u = kf[0] * x[0] + kf[1] * x[1] + kf[2] * x[2] + kf[3] * x[3]
                fallback = True
                self.counts.fallback_cycles += 1
                self._ramp_from = None
                self.h = (math.nan,) * 4
            else:
                m = memberships(self._ms, self._mu, *self._ranges)
                clamped = m.clamped
                self.counts.premise_clamps += clamped
                K = self._K
                if self._members:
                    k = self._bank_step(time)
                    if k != SAFE:
                        K = self._member_K[k]
                u = pdc_force(m.h, K, self._x)
                if self._ramp_from is not None:
                    u = self._blend(u)
                if self._law_row is not None:
                    u = self._vehicle_step(time, u)
                self.h = m.h
                if self._h_ring:
                    mismatch = self._premise_moved(m.h)
            self.counts.active_cycles += 1
            if not math.isfinite(u):  # NaN passes any abs(u) > limit test: check it by name
                self.counts.nonfinite += 1
                self._streak = 0
                transition = Transition(time, self.mode, Mode.FAILSAFE, "non-finite force from the control law")
                self.mode = Mode.FAILSAFE
                self.counts.mode_transitions += 1
                u = 0.0
        else:
            self._ramp_from = None  # the law does not act here: ACTIVE starts again from the new one
            u = self._u * math.exp(-max(period, 0.0) / DECAY_TAU_S) if self.mode is Mode.DEGRADED else 0.0
        if u != 0.0 and state_age > self._dbar:  # acting on a state older than the certified delay bound
            late = True
            self.counts.delay_exceeded += 1
        lim = self._limit
        if abs(u) > lim:
            u = math.copysign(lim, u)
            saturated = True
            self.counts.saturations += 1
        self._u = u
        self.health.command(time, u, self.mode is Mode.ACTIVE and not saturated)
        values = (u, self.mode, self._x_counter, saturated, clamped, late, not fresh, fallback, mismatch)
        fid, payload = self.tx.encode_values(Kind.FORCE_CMD, values)
        self.counts.commands += 1
        return Output(fid, payload, values, fresh_rx, transition)

    @property
    def law_has_fallback(self) -> bool:
        """Whether the vehicle law brings its own decentralised fallback (else the corner design falls back)."""
        return self._fb_row is not None

    def _vehicle_step(self, time: float, u_corner: float) -> float:
        """This cycle's command under a vehicle law: the law's row while the other corners' states are valid and
        at most :data:`CROSS_TICKS_MAX` ticks older than this corner's and their controllers are heard ACTIVE
        (:data:`PEER_CMD_AGE_PERIODS`); else the law's decentralised fallback on this corner's own state (or,
        in a file without one, the corner design's ``u_corner``). The law takes over with a ramp."""
        row = self._law_row
        assert row is not None
        own = self._own
        ys, ts, cs = self._ys, self._ys_t, self._ys_c
        ys[own], ts[own], cs[own] = self._x, self._x_t, self._x_counter
        t_own, c_own = self._x_t, self._x_counter
        why = ""
        for j in range(4):
            if j == own:
                continue
            behind = (c_own - cs[j]) % COUNTER_MODULO  # COUNTER_MODULO - 1: one tick ahead (read before our own)
            if t_own - ts[j] > self._cross_age or CROSS_TICKS_MAX < behind < COUNTER_MODULO - 1:
                why = f"STATE_{Corner(j).name} is stale or failed E2E"
                break
            if time - self._pc_t[j] > self._peer_age or not self._pc_active[j]:
                why = f"the {Corner(j).name} controller is silent or not ACTIVE (FORCE_CMD_{Corner(j).name})"
                break
        acting = not why
        if acting != self.law_acting:
            self.law_change = LawChange(time, acting, why or "every corner's STATE and controller are current")
            if acting:
                self._law_i = 0
            else:
                self.counts.law_fallbacks += 1
            self.law_acting = acting
        if not acting:
            return self._fallback_u(u_corner)
        self.counts.law_cycles += 1
        u = 0.0
        for j in range(4):
            y = ys[j]
            b = 4 * j
            u += row[b] * y[0] + row[b + 1] * y[1] + row[b + 2] * y[2] + row[b + 3] * y[3]
        n = self._law_ramp_n
        if self._law_i < n:  # from the fallback to the law, bumplessly
            self._law_i += 1
            u_off = self._fallback_u(u_corner)
            u = u_off + self._law_i / n * (u - u_off)
        return u

    def _fallback_u(self, u_corner: float) -> float:
        """The command when the law does not act: its fallback's row on this corner's state, else ``u_corner``."""
        fb = self._fb_row
        if fb is None:
            return u_corner
        x = self._x
        return fb[0] * x[0] + fb[1] * x[1] + fb[2] * x[2] + fb[3] * x[3]

    def _bank_step(self, time: float) -> int:
        """The bank member acting this cycle (or SAFE): the supervisor first, then the selection."""
        h = self.health
        act = self._active
        trip = self._supervisor.check(time, None if act == SAFE else self._members[act], h.fast, h.excited,
                                      self._x[0], h.m_a)
        if trip:
            new, reason, blend = SAFE, trip, False
        else:
            c = select(act, self._since, time, h.m_a, h.confidence, time - self._est_t, self._members, self._floor)
            new, reason, blend = c.member, c.reason, True
        if new != act:
            old_K = self._K if act == SAFE else self._member_K[act]
            if blend:
                self._ramp_from = (old_K, self._ranges)
                self._ramp_i, self._ramp_n = 0, max(1, round(RELOAD_RAMP_S / self._period))
            else:
                self._ramp_from = None
            self._active = new
            self._since = time
            self.counts.member_switches += 1
            self.member_change = MemberChange(time, act, new, reason)
        return new

    @property
    def supervisor_trips(self) -> int:
        return self._supervisor.trips

    @property
    def active_member(self) -> int:
        """The bank member acting (``controller.bank.SAFE``: the file's own gains, or no bank)."""
        return self._active

    def _premise_moved(self, h: tuple[float, float, float, float]) -> bool:
        """Did the weights move by more than delta over tau = dbar + premise age (a ring entry per cycle)? Counted."""
        ring, k = self._h_ring, self._h_k
        old = ring[k]
        ring[k] = h
        self._h_k = (k + 1) % len(ring)
        if old is None:
            return False
        assert self._delta is not None
        d = self._delta
        if (abs(h[0] - old[0]) > d or abs(h[1] - old[1]) > d or abs(h[2] - old[2]) > d
                or abs(h[3] - old[3]) > d):
            self.counts.premise_mismatches += 1
            return True
        return False

    def _encode(self, cmd: ForceCommand) -> tuple[int, bytes]:
        out = self.tx.encode(cmd)
        self.counts.commands += 1
        return out

    # --- status frames (cheap; sent by the loop at their own periods) ---------------

    @property
    def state(self) -> tuple[float, float, float, float]:
        """The newest valid state (what the law acts on)."""
        return self._x

    def rejected(self) -> int:
        return self.rx.rejected()

    def status_frame(self, overruns: int, dropped: int = 0) -> tuple[int, bytes]:
        """CTRL_STATUS; every counter wraps (mod 2**bits, see the DBC): a receiver takes differences.

        ``dropped`` is what the transport threw away before the E2E check (it counts
        in ``rejected`` with the E2E failures).
        """
        st = CtrlStatus(self.mode, self.counts.mode_transitions % 256, wrap_count(overruns, 12),
                        wrap_count(self.rejected() + dropped, 12), wrap_count(self.counts.premise_clamps, 8),
                        wrap_count(self.counts.premise_mismatches, 8))
        return self.tx.encode(st)

    def health_frame(self) -> tuple[int, bytes]:
        """CTRL_HEALTH: the actuator-effectiveness estimate, its confidence, the degraded flag and the bank member."""
        h = self.health
        act = self._active
        return self.tx.encode(CtrlHealth(h.m_a, h.confidence, h.degraded, h.excited, 15 if act == SAFE else act,
                                         bool(self._members), self._supervisor.holding,
                                         self.counts.member_switches % 256, self.law_acting,
                                         self._law_row is not None and not self.law_acting))

    def info_frame(self, latency_p99: float) -> tuple[int, bytes]:
        p99 = min(max(latency_p99, 0.0), LATENCY_FIELD_MAX) if math.isfinite(latency_p99) else 0.0
        return self.tx.encode(CtrlInfo(self.gains_file.hash32, p99, self.params.certified))
