"""Offline mode: the emulator closed in-process with a controller object (no bus).

The controller samples the state at each frame start t_k and its command is stamped
at t_k (zero transport latency); the actuator then delays it by d(t). This is the
reference the bus runs are compared against.

With the compiled kernel (:mod:`plant_emulator.compiled`), a run whose controllers
are all :class:`Pdc` or :class:`Passive` (side by side in :class:`Mixed` too) runs
whole in compiled code, controller included; any other controller object is called
frame by frame from Python around the compiled physics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from plant_emulator import compiled
from plant_emulator.metrics import Metrics
from plant_emulator.sim import OFFLINE_CHUNK_FRAMES, QuarterCarSim, Setup, resolve_kernel
from qcar_model.gainsfile import GainsFile
from qcar_model.membership import memberships
from qcar_model.pdc import pdc_forces

Array = NDArray[np.float64]


class Controller(Protocol):
    lanes: int

    def forces(self, t: float, x: Array, ms: float, mu: float) -> Array:
        """Commands (L,) for states ``x`` (4, L) and measured masses at time ``t``."""
        ...


@dataclass
class Passive:
    """No actuator force (the passive suspension)."""

    lanes: int = 1

    def forces(self, t: float, x: Array, ms: float, mu: float) -> Array:
        return np.zeros(self.lanes)


@dataclass
class Pdc:
    """PDC law (eq. 11) with one gain set per lane; premise ranges from the gains files."""

    gains: Array  # (L, 4, 4)
    ranges: tuple[float, float, float, float]
    lanes: int = field(init=False)
    clamps: int = 0

    def __post_init__(self) -> None:
        self.gains = np.asarray(self.gains, dtype=float)
        self.lanes = self.gains.shape[0]

    @classmethod
    def from_files(cls, files: list[GainsFile]) -> Pdc:
        """The PDC law of gains files; a design bank is refused (its law needs the service's estimator in the
        loop: ``hil.inloop.ServiceLaw``, which ``qcar-bench`` uses)."""
        for f in files:
            if f.bank:
                raise ValueError(f"{f.path}: a design bank: its members are chosen by the controller's health "
                                 "estimate, so it runs only against qcar-ctrl (qcar-bench, or qcar-bench "
                                 "--compare --offline-only)")
        v = files[0].vehicle
        ranges = (v.ms_min, v.ms_max, v.mu_min, v.mu_max)
        for f in files[1:]:
            fv = f.vehicle
            if (fv.ms_min, fv.ms_max, fv.mu_min, fv.mu_max) != ranges:
                raise ValueError(f"{f.path}: premise ranges differ from {files[0].path}; run them separately")
        return cls(np.stack([f.gains for f in files]), ranges)

    def forces(self, t: float, x: Array, ms: float, mu: float) -> Array:
        m = memberships(ms, mu, *self.ranges)
        self.clamps += m.clamped
        return pdc_forces(np.asarray(m.h), self.gains, x)


@dataclass
class Mixed:
    """Several controllers side by side, their lanes concatenated in order."""

    parts: list[Controller]
    lanes: int = field(init=False)

    def __post_init__(self) -> None:
        self.lanes = sum(p.lanes for p in self.parts)

    def forces(self, t: float, x: Array, ms: float, mu: float) -> Array:
        out, i = [], 0
        for p in self.parts:
            out.append(p.forces(t, x[:, i : i + p.lanes], ms, mu))
            i += p.lanes
        return np.concatenate(out)


@dataclass
class Trace:
    """Frame-end samples of a run (only when asked for)."""

    t: list[float] = field(default_factory=list)
    accel: list[Array] = field(default_factory=list)
    x: list[Array] = field(default_factory=list)
    force: list[Array] = field(default_factory=list)

    def arrays(self) -> dict[str, Array]:
        return {"t": np.asarray(self.t), "accel": np.asarray(self.accel), "x": np.asarray(self.x),
                "force": np.asarray(self.force)}


#: Premise range of a passive lane in the compiled loop (its gains are zero: the weights do not matter).
_PASSIVE_RANGES = (1.0, 2.0, 1.0, 2.0)


def _law_lanes(controller: Controller) -> list[tuple[Controller, Array, tuple[float, ...]]] | None:
    """(part, gains (l, 4, 4), premise ranges) per PDC or passive part, in lane order; None for any other controller."""
    if isinstance(controller, Mixed):
        out: list[tuple[Controller, Array, tuple[float, ...]]] = []
        for p in controller.parts:
            sub = _law_lanes(p)
            if sub is None:
                return None
            out += sub
        return out
    if isinstance(controller, Pdc):
        return [(controller, controller.gains, controller.ranges)]
    if isinstance(controller, Passive):
        return [(controller, np.zeros((controller.lanes, 4, 4)), _PASSIVE_RANGES)]
    return None


def _simulate_compiled(setup: Setup, parts: list[tuple[Controller, Array, tuple[float, ...]]],
                       trace: bool) -> tuple[Metrics, Trace | None]:
    gains = np.concatenate([g for _, g, _ in parts])
    ranges = np.array([r for _, g, r in parts for _ in range(g.shape[0])], dtype=float)
    res = compiled.closed_loop(setup, gains, ranges, trace)
    lane = 0
    for part, g, _ in parts:
        if isinstance(part, Pdc):  # one count per frame whose masses were out of range, as Pdc.forces counts
            part.clamps += int(res.clamps[lane])
        lane += g.shape[0]
    metrics = Metrics(gains.shape[0])
    metrics.add_totals(res.frames, res.sq, res.pk)
    tr = None
    if res.trace is not None:
        a = res.trace
        tr = Trace(list(a["t"]), list(a["accel"]), list(a["x"]), list(a["force"]))
    return metrics, tr


def simulate(setup: Setup, controller: Controller, trace: bool = False) -> tuple[Metrics, Trace | None]:
    """Run ``setup`` closed with ``controller`` for ``setup.duration``; the road may have 1 or L lanes."""
    if resolve_kernel(setup.kernel) == "compiled" and compiled.unsupported(setup) is None:
        parts = _law_lanes(controller)
        if parts is not None:
            return _simulate_compiled(setup, parts, trace)
    sim = QuarterCarSim(setup, lanes=controller.lanes, chunk=OFFLINE_CHUNK_FRAMES)
    tr = Trace() if trace else None
    for _ in range(setup.frames):
        sim.actuator.command(sim.t, controller.forces(sim.t, sim.x, sim.ms, sim.mu))
        sim.advance()
        if tr is not None:
            tr.t.append(sim.t)
            tr.accel.append(sim.accel.copy())
            tr.x.append(sim.x.copy())
            tr.force.append(sim.force.copy())
    return sim.metrics, tr
