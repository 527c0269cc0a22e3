"""The emulated quarter car: physics + actuator + road + masses, advanced frame by frame.

One :class:`QuarterCarSim` serves both modes: offline (closed in-process with a
controller object, :mod:`plant_emulator.offline`) and on the bus
(:mod:`plant_emulator.busmode`). A *frame* is one bus period (default 1 ms); inside
it the physics takes ``substeps`` RK4 steps, by default as many as give an internal
rate of at least 10 kHz whatever the bus period (10 at 1 ms, 200 at 20 ms). Several
independent *lanes* (controllers, seeds, roads) run side by side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from plant_emulator.actuator import Actuator, ActuatorConfig
from plant_emulator.metrics import Metrics
from plant_emulator.physics import STAGES, FrameMaps, acceleration, frame_maps, propagate, tire_load_ratio
from plant_emulator.profiles import Delay, DelayProfile, Fault, Masses, MassProfile
from plant_emulator.roads import Road, SineRoad
from qcar_model.vehicle import Vehicle

Array = NDArray[np.float64]

#: Default internal integration rate, Hz: the RK4 step is at most 0.1 ms at any bus period.
DEFAULT_INTERNAL_RATE = 10_000.0
DEFAULT_PERIOD = 1e-3
#: ``Setup.substeps`` value that asks for :func:`substeps_for` the period.
AUTO_SUBSTEPS = 0
#: Frames whose command-independent inputs (stage masses, RK4 maps, road velocities) are computed in one
#: vectorised call: per frame, numpy's call overhead was most of a real-time plant's 1 ms budget. Measured
#: here (1 lane, paper masses): a chunk of 1 / 4 / 8 / 16 / 64 frames costs 190 / 148 / ~190 / 263 / 773 us,
#: a frame's own integration ~90 us. 8 keeps one chunk well inside one frame's slack (see :meth:`prepare`).
CHUNK_FRAMES = 8


def substeps_for(period: float, rate: float = DEFAULT_INTERNAL_RATE) -> int:
    """RK4 steps per bus period for an internal rate of at least ``rate`` Hz."""
    return max(1, math.ceil(period * rate - 1e-9))  # the 1e-9 keeps 1 ms x 10 kHz at 10, not 11


@dataclass(frozen=True)
class Setup:
    """Everything physical about a run (the scenario minus bus settings)."""

    vehicle: Vehicle
    road: Road = field(default_factory=SineRoad)
    masses: MassProfile = field(default_factory=Masses)
    delay: DelayProfile = field(default_factory=Delay)
    fault: Fault = field(default_factory=Fault)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    duration: float = 10.0
    period: float = DEFAULT_PERIOD
    # RK4 steps per period as asked; AUTO_SUBSTEPS follows the period (a --rate override too)
    substeps: int = AUTO_SUBSTEPS

    def __post_init__(self) -> None:
        if not (self.period > 0 and self.substeps >= 0 and self.duration > 0):
            raise ValueError("setup: period and duration must be > 0 and substeps >= 1 (or 0 for the default)")

    @property
    def steps(self) -> int:
        """RK4 steps per period: ``substeps``, or :func:`substeps_for` the period."""
        return self.substeps if self.substeps != AUTO_SUBSTEPS else substeps_for(self.period)

    @property
    def internal_rate(self) -> float:
        """The physics' integration rate, Hz."""
        return self.steps / self.period

    @property
    def frames(self) -> int:
        return round(self.duration / self.period)


class QuarterCarSim:
    """State of ``lanes`` quarter cars at time :attr:`t`; :meth:`advance` moves one frame.

    After each frame the frame-end figures are available: :attr:`accel` (z1),
    :attr:`force` (applied), :attr:`ms`, :attr:`mu`, and they are added to
    :attr:`metrics`.
    """

    def __init__(self, setup: Setup, lanes: int | None = None, t0: float = 0.0) -> None:
        self.setup = setup
        self.v = setup.vehicle
        self.lanes = lanes if lanes is not None else setup.road.lanes
        if setup.road.lanes not in (1, self.lanes):
            raise ValueError(f"road has {setup.road.lanes} lanes, simulation {self.lanes}")
        self.h = setup.period / setup.steps
        self.t0 = t0
        self.t = t0
        self.k = 0
        self.x = np.zeros((4, self.lanes))
        self.actuator = Actuator(setup.delay, setup.fault, setup.actuator, self.lanes, t0=t0)
        self.metrics = Metrics(self.lanes)
        self.accel = np.zeros(self.lanes)
        self.force = np.zeros(self.lanes)
        self.ms, self.mu = (float(m) for m in setup.masses.at(np.array(t0)))
        self._sub = np.arange(setup.steps, dtype=float)
        self._const_masses = isinstance(setup.masses, Masses) and setup.masses.ms_amp == 0 == setup.masses.mu_amp
        self._chunk_k = -CHUNK_FRAMES  # first frame of the precomputed chunk
        self._stage_t: Array = np.empty((0, 0, 3))
        self._M: Array = np.empty((0, 4, 4))
        self._G: Array = np.empty((0, 4, 6))
        self._w: Array = np.empty((0, 0, 3, 1))

    def _precompute(self) -> None:
        """Stage times, RK4 maps and road velocities of frames k .. k + CHUNK_FRAMES - 1 (no command needed)."""
        s, n = self.setup, self._sub.size
        frames = self.t0 + (self.k + np.arange(CHUNK_FRAMES)) * s.period  # the same sums as self.t per frame
        starts: Array = frames[:, None] + self._sub * self.h  # (C, n)
        stage_t = starts[..., None] + self.h * STAGES  # (C, n, 3)
        if self._const_masses:
            ms0, mu0 = s.masses.at(stage_t[0])
            one = frame_maps(self.v, ms0, mu0, self.h)
            M, G = np.tile(one.M, (CHUNK_FRAMES, 1, 1)), np.tile(one.G, (CHUNK_FRAMES, 1, 1))
        else:
            ms_s, mu_s = s.masses.at(stage_t.reshape(-1, 3))
            maps = frame_maps(self.v, ms_s, mu_s, self.h)
            M, G = maps.M, maps.G
        self._stage_t, self._M, self._G = stage_t, M.reshape(CHUNK_FRAMES, n, 4, 4), G.reshape(CHUNK_FRAMES, n, 4, 6)
        w = s.road.stage_velocity(starts.reshape(-1), self.h)  # (C n, 3, L or 1)
        self._w = w.reshape(CHUNK_FRAMES, n, *w.shape[1:])
        self._chunk_k = self.k

    def prepare(self) -> bool:
        """Precompute the next frame's command-independent inputs if its chunk is not ready yet.

        A real-time caller calls this in the slack after the frame's output is sent, so
        the chunk's cost never delays a STATE frame; :meth:`advance` does it itself
        otherwise. Returns whether a chunk was computed.
        """
        if 0 <= self.k - self._chunk_k < CHUNK_FRAMES:
            return False
        self._precompute()
        return True

    def advance(self) -> None:
        """Integrate from :attr:`t` to :attr:`t` + period with the commands the actuator holds."""
        s = self.setup
        self.prepare()
        j = self.k - self._chunk_k
        stage_t = self._stage_t[j]  # (n, 3)
        maps = FrameMaps(self._M[j], self._G[j])
        f = self.actuator.applied(stage_t)  # (n, 3, L)
        w = self._w[j]  # (n, 3, L or 1)
        self.x = propagate(self.x, maps, f, w)
        self.k += 1
        self.t = self.t0 + self.k * s.period  # no accumulated rounding
        self.force = f[-1, -1]
        ms, mu = s.masses.at(np.array(self.t))
        self.ms, self.mu = float(ms), float(mu)
        self.accel = acceleration(self.v, self.x, self.force, self.ms)
        self.metrics.add(self.accel, self.x[0], self.x[0] / self.v.zmax,
                         tire_load_ratio(self.v, self.x, self.ms, self.mu), self.force)

    @property
    def delay_now(self) -> float:
        return float(self.setup.delay.at(np.array(self.t)))

    @property
    def fault_now(self) -> float:
        return float(self.setup.fault.at(np.array(self.t)))
