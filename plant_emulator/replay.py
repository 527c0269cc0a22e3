"""Open-loop replay of the plant: a run's recorded FORCE_CMDs through the emulator's physics, no bus.

    qcar-plant replay bus.log --scenario S [--corner FL] [--json]

The bus plant's time line is rebuilt from its own STATE frames (:func:`time_origin`):
STATE k left at t0 + k P plus that frame's wake-up and work (never negative). Each
valid FORCE_CMD (the plant's E2E check, as live) is then applied as the live loop
did: at the first tick at or after its receive stamp, with that stamp (capped at the
tick) as the receive time, through the same delay line, lag, fault, limit and timeout
(:class:`~plant_emulator.sim.QuarterCarSim`). The metrics are the live run's to within
what the log cannot say: when, inside a tick, the live read happened (a command that
arrived between the tick and the read is applied one tick later here).
"""

from __future__ import annotations

import math
from typing import Any

import can
import numpy as np

from can_db import Corner, E2EReceiver, E2EStatus, ForceCommand, Kind, Node, decode
from plant_emulator.scenario import Scenario
from plant_emulator.sim import QuarterCarSim, Setup


class PlantReplayError(ValueError):
    """A log this replay cannot use (one line)."""


#: Whole periods searched for the first tick's lateness (the plant's first tick also builds its codecs).
FIRST_TICK_LATE_MAX = 20
#: Seconds of the run the search compares (the states diverge slowly with a wrong origin: 1 s tells).
SEARCH_S = 1.0


def deadline_phase(stamps: list[float], period: float) -> float:
    """The deadline just before the first STATE, from the stamps' phases alone (modulo whole periods).

    Every STATE leaves some wake-up and work after its tick's deadline t0 + k P, and ticks
    may be skipped (an overrun), so k is not the STATE's index. The deadlines' phase is
    where the stamps' phases (mod P) begin: just after the widest empty arc of the circle.
    """
    ph = np.sort(np.mod(np.asarray(stamps) - stamps[0], period))
    gaps = np.diff(np.concatenate([ph, [ph[0] + period]]))
    start = float(ph[(int(np.argmax(gaps)) + 1) % len(ph)])
    return stamps[0] - (0.0 - start) % period


def _commands(msgs: list[can.Message], fid: int, t0: float, corner: Corner, period: float) -> list[tuple[float, float]]:
    rx = E2EReceiver.for_node(Node.PLANT, corner, t0=0.0, period=period)  # as the live plant's receiver
    out = []
    for m in msgs:
        if m.arbitration_id != fid:
            continue
        rel = m.timestamp - t0
        got = rx.check(fid, bytes(m.data), rel)
        if got.status is E2EStatus.OK and isinstance(got.value, ForceCommand) and math.isfinite(got.value.force):
            out.append((rel, got.value.force))
    return out


def _run(setup: Setup, cmds: list[tuple[float, float]], frames: int) -> tuple[QuarterCarSim, np.ndarray]:
    """The physics over ``frames`` ticks with ``cmds`` applied as the live loop did; the state after each tick."""
    sim = QuarterCarSim(setup, lanes=1)
    act, P = sim.actuator, setup.period
    xs = np.zeros((frames + 1, 4))
    i = 0
    for k in range(frames + 1):
        t_k = k * P
        while i < len(cmds) and cmds[i][0] <= t_k:  # what tick k read: the commands already there
            t_rx = min(cmds[i][0], t_k)
            last = act.line.last_time
            act.command(t_rx if last is None else max(t_rx, last), cmds[i][1])
            i += 1
        while sim.k < k:
            sim.advance()
        xs[k] = sim.x[:, 0]
    return sim, xs


def time_origin(msgs: list[can.Message], setup: Setup, corner: Corner) -> float:
    """The bus plant's frame-0 deadline t0: the phase from :func:`deadline_phase`, the whole periods by
    which the first tick was late from the states themselves: the candidate whose replayed states best
    match the logged STATE frames over the first :data:`SEARCH_S` (the road and the masses are functions
    of the plant's time, so a wrong origin shows at once)."""
    P = setup.period
    sid, fid = Kind.STATE.frame_id(corner), Kind.FORCE_CMD.frame_id(corner)
    st = [m for m in msgs if m.arbitration_id == sid]
    base = deadline_phase([m.timestamp for m in st], P)
    frames = min(setup.frames, max(1, round(SEARCH_S / P)))
    logged = np.array([[v.x1, v.x3] for v in (decode(sid, bytes(m.data))[2] for m in st)  # type: ignore[union-attr]
                       ])
    stamps = np.array([m.timestamp for m in st])

    def mismatch(j: int) -> float:
        t0 = base - j * P
        _, xs = _run(setup, _commands(msgs, fid, t0, corner, P), frames)
        k = np.floor((stamps - t0) / P + 1e-6).astype(int)
        ok = (k >= 0) & (k <= frames)
        if not np.any(ok):
            return math.inf
        return float(np.mean((logged[ok, 0] - xs[k[ok], 0]) ** 2 + (0.01 * (logged[ok, 1] - xs[k[ok], 2])) ** 2))

    return base - min(range(FIRST_TICK_LATE_MAX), key=mismatch) * P


def replay_plant(msgs: list[can.Message], sc: Scenario, corner: Corner = Corner.FL) -> dict[str, Any]:
    """Metrics of ``sc``'s physics driven by the FORCE_CMDs of ``msgs`` (see the module docstring)."""
    s = sc.setup
    sid, fid = Kind.STATE.frame_id(corner), Kind.FORCE_CMD.frame_id(corner)
    states = sum(1 for m in msgs if m.arbitration_id == sid)
    if not states:
        raise PlantReplayError(f"no STATE of corner {corner.name} (0x{sid:03X}) in the log: no time line")
    t0 = time_origin(msgs, s, corner)
    cmds = _commands(msgs, fid, t0, corner, s.period)
    sim, _ = _run(s, cmds, s.frames)
    return {"scenario": sc.name, "commands": len(cmds), "states": states, "t0": t0, "metrics": sim.metrics.lane(0)}
