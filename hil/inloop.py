"""The controller service's own law in the offline loop: ``SuspensionController`` fed the frames a plant sends.

:class:`ServiceLaw` is an offline controller (:class:`plant_emulator.offline.Controller`, one
lane) that encodes each frame's state as the plant's STATE frame (E2E-protected, the DBC's
scaling) and the masses as MASS every :data:`MASS_PERIOD_S`, and hands them to
:meth:`controller.core.SuspensionController.update` at the frame's time: the estimator,
the bank's selection and supervisor, the modes and the saturation are exactly the
service's. What it leaves out is only the bus: the transport delay and the jitter. It
keeps a trace of what the service would report (the acting member, the estimates).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from can_db import Corner, E2ETransmitter, Kind, MassFrame, Node, StateFrame, cycle_time_s
from controller.core import ControllerParams, SuspensionController
from plant_emulator.physics import Array
from qcar_model.gainsfile import GainsFile

#: MASS frames' period (s): the DBC's (GenMsgCycleTime), as the plant sends them
MASS_PERIOD_S = cycle_time_s(Kind.MASS)


@dataclass
class ServiceLaw:
    """One lane closed by the service's controller (see the module docstring)."""

    gains: GainsFile
    rate: float = 1000.0
    lanes: int = 1
    t: list[float] = field(default_factory=list)
    member: list[int] = field(default_factory=list)
    m_a: list[float] = field(default_factory=list)
    fast: list[float] = field(default_factory=list)
    confidence: list[float] = field(default_factory=list)
    changes: list[tuple[float, int, int, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.ctrl = SuspensionController(self.gains, ControllerParams(Corner.FL, self.rate))
        self.ctrl.configure()
        self.ctrl.activate(0.0)
        self.tx = E2ETransmitter(Node.PLANT, Corner.FL)
        self._next_mass = 0.0
        self._last = 0.0

    def forces(self, t: float, x: Array, ms: float, mu: float) -> Array:
        frames = []
        if t >= self._next_mass - 1e-12:
            fid, p = self.tx.encode(MassFrame(float(ms), float(mu)))
            frames.append((fid, p, t))
            self._next_mass += MASS_PERIOD_S
        fid, p = self.tx.encode(StateFrame(float(x[0, 0]), float(x[1, 0]), float(x[2, 0]), float(x[3, 0])))
        frames.append((fid, p, t))
        c = self.ctrl
        out = c.update(t, t - self._last, frames)
        self._last = t
        h = c.health
        self.t.append(t)
        self.member.append(c.active_member)
        self.m_a.append(h.m_a)
        self.fast.append(h.fast)
        self.confidence.append(h.confidence)
        if c.member_change is not None:
            self.changes.append(tuple(c.member_change))  # type: ignore[arg-type]
            c.member_change = None
        return np.array([out.values[0]])
