"""The at-once loop of ``Service`` on a virtual clock: which cycle answers which STATE, and when.

The service's clock and sleeps are replaced by a virtual clock and its bus by a
scripted reader, so the loop's policy runs deterministically: a state is answered at
the instant it arrives (virtual time does not move while the loop computes), a late
state does not push its successors into waiting for the next slot, and a silent bus
keeps the grid.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import can
import pytest

import controller.service as service_mod
from can_db import Corner, Kind, MassFrame, StateFrame, decode, encode
from controller.core import ControllerParams, SuspensionController
from controller.service import Service
from qcar_model.gainsfile import load_gains

KA = load_gains("qcar_model/data/paper_Ka.toml")
P_NS = 1_000_000
SID, MID, FID = (k.frame_id(Corner.FL) for k in (Kind.STATE, Kind.MASS, Kind.FORCE_CMD))


class Clock:
    def __init__(self) -> None:
        self.t = 10 * P_NS

    def now(self) -> int:
        return self.t

    def sleep_until(self, t: int) -> None:
        self.t = max(self.t, t)

    def sleep_until_or(self, t: int, should_stop: Any, slice_ns: int = 0) -> bool:
        self.sleep_until(t)
        return bool(should_stop())


class Reader:
    """Frames that arrive at scripted virtual times; ``wait`` moves the clock to the next one."""

    can_wait = True
    failing = False

    def __init__(self, clock: Clock, script: list[tuple[int, int, bytes]]) -> None:
        self.clock, self.script = clock, sorted(script, key=lambda s: s[0])
        self.i = 0

    def read_frames(self, raw: bool = False) -> tuple[list[Any], None]:
        out: list[Any] = []
        while self.i < len(self.script) and self.script[self.i][0] <= self.clock.t:
            t, fid, data = self.script[self.i]
            out.append((fid, data, t / 1e9) if raw else
                       can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=t / 1e9))
            self.i += 1
        return out, None

    def wait(self, timeout_s: float) -> bool:
        until = self.clock.t + round(timeout_s * 1e9)
        if self.i < len(self.script) and self.script[self.i][0] <= until:
            self.clock.t = max(self.clock.t, self.script[self.i][0])
            return True
        self.clock.t = until
        return False

    def dropped(self) -> int:
        return 0


class Sent:
    def __init__(self, clock: Clock) -> None:
        self.clock, self.frames = clock, []  # type: ignore[var-annotated]

    def send(self, fid: int, payload: bytes) -> None:
        self.frames.append((self.clock.t, fid, payload))

    def flush(self) -> int:
        return 0


class Stamps:
    def mono(self, stamp: float, fallback: float) -> float:
        return stamp

    def resync(self) -> None:
        pass


def run(monkeypatch: pytest.MonkeyPatch, arrivals: list[int], until_ns: int,
        lockstep: bool = False) -> tuple[Service, list[Any], Clock]:
    """The loop against STATEs arriving at ``arrivals`` (ns) and MASS every 10 ms; stops at ``until_ns``."""
    clock = Clock()
    for name in ("now_ns", "sleep_until", "sleep_until_or"):
        monkeypatch.setattr(service_mod, name, getattr(clock, name.replace("_ns", "")))
    script = [(t, SID, encode(StateFrame(0.001, 0.0, 0.0, 0.0), Corner.FL, k % 16)[1])
              for k, t in enumerate(arrivals)]
    script += [(t, MID, encode(MassFrame(973.0, 114.0), Corner.FL, k % 16)[1])
               for k, t in enumerate(range(clock.t, until_ns, 10 * P_NS))]
    ctrl = SuspensionController(KA, ControllerParams(Corner.FL, 1000.0))
    ctrl.configure()
    svc = Service(ctrl, can.Bus(interface="virtual", channel="answer-policy"), lockstep=lockstep)
    svc.reader, svc.tx, svc.rxclock, svc.at_once = Reader(clock, script), Sent(clock), Stamps(), True  # type: ignore
    svc.run(lambda: clock.t >= until_ns)
    svc.bus.shutdown()
    cmds = [(t, decode(fid, p)[2]) for t, fid, p in svc.tx.frames if fid == FID]  # type: ignore[attr-defined]
    return svc, cmds, clock


def answered_at(cmds: list[Any], arrivals: list[int]) -> list[int]:
    """For each state, the delay (ns) to the first command that carries its counter after it arrived."""
    out = []
    for k, t in enumerate(arrivals):
        out.append(next(tc - t for tc, c in cmds if tc >= t and c.state_counter == k % 16))
    return out


def test_every_state_is_answered_the_instant_it_arrives_and_a_late_one_delays_no_other(
        monkeypatch: pytest.MonkeyPatch) -> None:
    start = 12 * P_NS + P_NS // 2  # mid-slot of the loop's grid (t0 = 11 ms: the clock starts at 10 ms)
    arrivals = [start + k * P_NS for k in range(300)]
    for k in (100, 101, 200):  # late past their slot's deadline, into the next slot
        arrivals[k] += 7 * P_NS // 10
    svc, cmds, _ = run(monkeypatch, arrivals, start + 310 * P_NS)
    delays = answered_at(cmds, arrivals)
    assert max(delays[20:]) == 0, [(k, d) for k, d in enumerate(delays) if d]
    # each late state left a deadline cycle without a state; the next slot answered it and its own state
    assert svc.second_answers == 2  # 101's successor and 200's (100's slot ended before 101 came: owed again)
    # never more than two commands in a slot, and on average one per period
    def slot(t: int) -> int:  # slot (t0 + (k - 1) P, t0 + k P], t0 = 11 ms
        return (t - 11 * P_NS - 1) // P_NS

    per_slot = Counter(slot(t) for t, _ in cmds[:-1])
    # the slots where a late state and its successor both arrived got two commands; no other slot did
    assert sorted(k for k, n in per_slot.items() if n > 1) == [slot(arrivals[101]), slot(arrivals[200])]
    assert max(per_slot.values()) == 2 and cmds[-1][1].mode.name == "STOPPED"


def test_a_state_lost_for_good_does_not_double_the_rate_and_a_silent_bus_keeps_the_grid(
        monkeypatch: pytest.MonkeyPatch) -> None:
    start = 12 * P_NS + P_NS // 2
    arrivals = [start + k * P_NS for k in range(200) if k != 50 and not 120 <= k < 150]
    svc, cmds, _ = run(monkeypatch, arrivals, start + 200 * P_NS)
    assert max(answered_at(cmds, arrivals)[20:]) == 0
    assert svc.second_answers == 0  # a lost state leaves nothing to answer twice
    times = [t for t, _ in cmds]
    silent = [t for t in times if start + 120 * P_NS <= t < start + 150 * P_NS - P_NS]
    # in the silence: one command per grid deadline (t0 + k P), no spinning, nothing in between
    assert silent and all((t - 11 * P_NS) % P_NS == 0 for t in silent)
    # one command per slot (t0 + (k - 1) P, t0 + k P], the final STOPPED apart
    slots = [(t - 11 * P_NS - 1) // P_NS for t, c in cmds[:-1]]
    assert len(slots) == len(set(slots)) and cmds[-1][1].mode.name == "STOPPED"


def test_in_lockstep_states_far_apart_by_the_wall_clock_are_not_stale(monkeypatch: pytest.MonkeyPatch) -> None:
    """A lock-step plant waiting on a slow host: a state every 8 periods of wall time, none missed."""
    start = 12 * P_NS + P_NS // 2
    arrivals = [start + 8 * k * P_NS for k in range(60)]
    _, wall, _ = run(monkeypatch, arrivals, arrivals[-1] + P_NS // 2)
    _, plant, _ = run(monkeypatch, arrivals, arrivals[-1] + P_NS // 2, lockstep=True)
    # on the wall clock every gap looks stale: the streak of fresh states never reaches ACTIVE ...
    assert {c.mode.name for _, c in wall} == {"INIT", "STOPPED"}
    # ... on the plant's clock every state after INIT is answered ACTIVE, by the law
    answers = [(t, c) for t, c in plant[:-1] if c.mode.name != "INIT"]
    assert answers and {c.mode.name for _, c in answers} == {"ACTIVE"}
    first = {}
    for t, c in plant:
        first.setdefault(c.state_counter, (t, c))
    law = [c.force for k, (t, c) in sorted(first.items()) if c.mode.name == "ACTIVE"]
    assert law and max(law) - min(law) < 1e-9  # the same state each time: the same force
