"""Open-loop replay of the plant: a run's recorded FORCE_CMDs through the emulator's physics, no bus.

    qcar-plant replay bus.log --scenario S [--corner FL] [--json]

The bus plant's time line is rebuilt from its own STATE frames: STATE k left at
t0 + k P plus that frame's wake-up and work (never negative), so t0 is the earliest
``stamp(STATE k) - k P``. Each valid FORCE_CMD (the plant's E2E check, as live) is then
applied at tick k as the live loop did: the first tick at or after its receive stamp,
with its stamp (capped at the tick) as the receive time, through the same delay
line, lag, fault and limit (:class:`~plant_emulator.sim.QuarterCarSim`). The metrics
are the live run's to within what the log cannot say: when, inside a tick, the live
read happened (a command that arrived between the tick and the read is applied one
tick later here).
"""

from __future__ import annotations

import math
from typing import Any

import can

from can_db import Corner, E2EReceiver, E2EStatus, ForceCommand, Kind, Node
from plant_emulator.scenario import Scenario
from plant_emulator.sim import QuarterCarSim


class PlantReplayError(ValueError):
    """A log this replay cannot use (one line)."""


def replay_plant(msgs: list[can.Message], sc: Scenario, corner: Corner = Corner.FL) -> dict[str, Any]:
    """Metrics of ``sc``'s physics driven by the FORCE_CMDs of ``msgs`` (see the module docstring)."""
    s = sc.setup
    P = s.period
    sid, fid = Kind.STATE.frame_id(corner), Kind.FORCE_CMD.frame_id(corner)
    states = [m.timestamp for m in msgs if m.arbitration_id == sid]
    if not states:
        raise PlantReplayError(f"no STATE of corner {corner.name} (0x{sid:03X}) in the log: no time line")
    t0 = min(t - k * P for k, t in enumerate(states))
    rx = E2EReceiver.for_node(Node.PLANT, corner, t0=0.0, period=P)  # as the live plant's receiver
    cmds: list[tuple[float, float]] = []
    for m in msgs:
        if m.arbitration_id != fid:
            continue
        rel = m.timestamp - t0
        got = rx.check(fid, bytes(m.data), rel)
        if got.status is E2EStatus.OK and isinstance(got.value, ForceCommand) and math.isfinite(got.value.force):
            cmds.append((rel, got.value.force))
    sim = QuarterCarSim(s, lanes=1)
    act = sim.actuator
    i = 0
    for k in range(s.frames + 1):
        t_k = k * P
        while i < len(cmds) and cmds[i][0] <= t_k:  # what tick k read: the commands already there
            t_rx = min(cmds[i][0], t_k)
            last = act.line.last_time
            act.command(t_rx if last is None else max(t_rx, last), cmds[i][1])
            i += 1
        while sim.k < k:
            sim.advance()
    out: dict[str, Any] = {"scenario": sc.name, "commands": len(cmds), "states": len(states),
                           "metrics": sim.metrics.lane(0)}
    return out
