"""The emulated quarter car: physics + actuator + road + masses, advanced frame by frame.

One :class:`QuarterCarSim` serves both modes: offline (closed in-process with a
controller object, :mod:`plant_emulator.offline`) and on the bus
(:mod:`plant_emulator.busmode`). A *frame* is one bus period (default 1 ms); inside
it the physics takes ``substeps`` RK4 steps, by default as many as give an internal
rate of at least 10 kHz whatever the bus period (10 at 1 ms, 200 at 20 ms). Several
independent *lanes* (controllers, seeds, roads) run side by side.

Kernels (``Setup.kernel``), all the same RK4 scheme (the tests hold them to each other
on every table cell):

``"compiled"``
    numba (the ``fast`` extra, :mod:`plant_emulator.compiled`): the frame's sub-steps
    on the state, no matrices; offline runs of PDC/passive lanes run whole in it.
``"frame"``
    numpy: the frame's sub-steps as one composed affine map
    (:func:`~plant_emulator.physics.compose`).
``"substep"``
    numpy: the sub-step maps one by one (:func:`~plant_emulator.physics.propagate`,
    the reference).
``"auto"`` (the default)
    ``"compiled"`` where numba is installed, else ``"frame"``.

Everything that needs no command (stage times, t - d(t), m_a(t), the masses, the
maps and, for the frame kernel, the road's whole contribution) is computed ahead for
:data:`CHUNK_FRAMES` frames at a time, so a frame itself costs one delay-line read and
one small matrix product.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from plant_emulator import compiled
from plant_emulator.actuator import Actuator, ActuatorConfig
from plant_emulator.metrics import Metrics
from plant_emulator.physics import (
    STAGES,
    FrameMap,
    FrameMaps,
    acceleration,
    chain,
    compose,
    frame_maps,
    propagate,
    tire_load_ratio,
)
from plant_emulator.profiles import Delay, DelayProfile, Fault, Masses, MassProfile
from plant_emulator.roads import Road, SineRoad
from qcar_model.vehicle import Vehicle

Array = NDArray[np.float64]

#: Default internal integration rate, Hz: the RK4 step is at most 0.1 ms at any bus period.
DEFAULT_INTERNAL_RATE = 10_000.0
DEFAULT_PERIOD = 1e-3
#: ``Setup.substeps`` value that asks for :func:`substeps_for` the period.
AUTO_SUBSTEPS = 0
#: Integration kernels (see the module docstring); the first is the default.
KERNELS = ("auto", "compiled", "frame", "substep")
#: Frames whose command-independent inputs (stage times, masses, RK4 maps, the road term) are built
#: together; :meth:`QuarterCarSim.prepare` builds the next chunk a stage at a time in the frames' slack.
#: Measured here (1 lane, paper masses, 1 ms frames): chunks of 16 / 32 / 64 frames cost ~80 / ~50 / ~36 us
#: per frame, their costliest stage ~210 / ~260 / ~360 us p99; 32 keeps every stage well inside one frame.
CHUNK_FRAMES = 32
#: Chunk of an offline run (no deadline to fit in): numpy's per-call cost spread over more frames.
OFFLINE_CHUNK_FRAMES = 128
#: Sub-steps whose maps one stage builds (time-varying masses; whole frames, at least one, per stage).
MAP_SUBSTEPS_PER_STAGE = 40
#: Stages the composition of a chunk's frame maps is split into (each one numpy pass over its sub-steps).
COMPOSE_STAGES = 5


def _compose_in_stages(M: Array, G: Array) -> Generator[None, None, FrameMap]:
    """:func:`~plant_emulator.physics.compose` split into a few stages (a real-time caller runs one per frame)."""
    n = M.shape[-3]
    step = max(1, math.ceil(n / COMPOSE_STAGES))
    parts = [(lo, min(n, lo + step)) for lo in range(0, n, step)]
    maps = [compose(M[:, lo:hi], G[:, lo:hi]) for lo, hi in parts[:1]]
    for lo, hi in parts[1:]:
        yield None
        maps.append(compose(M[:, lo:hi], G[:, lo:hi]))
    yield None
    return chain(maps)


def resolve_kernel(name: str) -> str:
    """The kernel ``name`` stands for: ``"auto"`` is ``"compiled"`` where numba imports, else ``"frame"``."""
    if name == "auto":
        return "compiled" if compiled.available() else "frame"
    if name == "compiled" and not compiled.available():
        raise ValueError(f"kernel 'compiled' needs numba: {compiled.INSTALL_HINT}")
    return name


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
    kernel: str = KERNELS[0]

    def __post_init__(self) -> None:
        if not (self.period > 0 and self.substeps >= 0 and self.duration > 0):
            raise ValueError("setup: period and duration must be > 0 and substeps >= 1 (or 0 for the default)")
        if self.kernel not in KERNELS:
            raise ValueError(f"setup: kernel must be one of {', '.join(KERNELS)}, got {self.kernel!r}")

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


@dataclass
class _Chunk:
    """Command-independent inputs of frames k0 .. k0 + C - 1 (see the module docstring)."""

    k0: int
    stage_t: Array  # (C, n, 3) stage times
    sent: Array  # (C, n, 3) t - d(t): when the command acting at each stage time was sent
    gain: Array  # (C, n, 3) m_a(t)
    ms_end: Array  # (C,) masses at each frame's end
    mu_end: Array
    Phi: Array | None = None  # frame kernel: (C, 4, 4), (C, 4, 3n), road term Gw w (C, 4, L or 1)
    Gf: Array | None = None
    road: Array | None = None
    M: Array | None = None  # sub-step kernel: (C, n, 4, 4), (C, n, 4, 6)
    G: Array | None = None
    w: Array | None = None  # sub-step and compiled kernels: road velocity (C, n, 3, L or 1)
    ims: Array | None = None  # compiled kernel: inverse masses at the stage times (C, n, 3)
    imu: Array | None = None


class QuarterCarSim:
    """State of ``lanes`` quarter cars at time :attr:`t`; :meth:`advance` moves one frame.

    After each frame the frame-end figures are available: :attr:`accel` (z1),
    :attr:`force` (applied), :attr:`ms`, :attr:`mu`; :attr:`metrics` holds them all
    (frames are recorded and added a chunk at a time, and whenever it is read).

    ``chunk`` is the number of frames whose command-independent inputs are computed
    together. A real-time caller calls :meth:`prepare` in each frame's slack: it
    builds the *next* chunk one stage at a time (a stage is a few vectorised numpy
    calls), so no frame carries a whole chunk's cost; :meth:`advance` finishes the
    build itself if it was not called enough (counted in :attr:`late_chunks`).
    Offline runs take a bigger chunk at once (numpy's per-call cost amortised further).
    """

    def __init__(self, setup: Setup, lanes: int | None = None, t0: float = 0.0, chunk: int = CHUNK_FRAMES) -> None:
        self.setup = setup
        self.v = setup.vehicle
        self.lanes = lanes if lanes is not None else setup.road.lanes
        if setup.road.lanes not in (1, self.lanes):
            raise ValueError(f"road has {setup.road.lanes} lanes, simulation {self.lanes}")
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1 frame, got {chunk}")
        self.h = setup.period / setup.steps
        self.t0 = t0
        self.t = t0
        self.k = 0
        self.x = np.zeros((4, self.lanes))
        self.actuator = Actuator(setup.delay, setup.fault, setup.actuator, self.lanes, t0=t0)
        self.chunk = chunk
        self.force = np.zeros(self.lanes)
        self.ms, self.mu = (float(m) for m in setup.masses.at(np.array(t0)))
        self.late_chunks = 0  # chunks advance() had to finish itself (prepare() not called often enough)
        self._metrics = Metrics(self.lanes)
        self._rec_x = np.zeros((chunk, 4, self.lanes))  # frame-end states and forces not yet in the metrics
        self._rec_f = np.zeros((chunk, self.lanes))
        self._rec_from = self._rec_n = 0  # chunk index of the first unflushed frame, frames recorded
        self._sub = np.arange(setup.steps, dtype=float)
        self._const_masses = isinstance(setup.masses, Masses) and setup.masses.ms_amp == 0 == setup.masses.mu_amp
        self.kernel = resolve_kernel(setup.kernel)
        self._frame_kernel = self.kernel == "frame"
        self._veh = compiled.vehicle_params(self.v)
        if self.kernel == "compiled":
            compiled.warm_up(self.lanes, setup.steps)  # load the machine code now, not in the first frame
        self._const_maps: tuple[Array, Array] | None = None  # (M, G) of one frame, constant masses only
        self._const_frame: FrameMap | None = None  # its composed map, likewise
        self._cur: _Chunk | None = None
        self._next: _Chunk | None = None
        self._build: Iterator[_Chunk | None] | None = None  # stages of the chunk after the current one

    # --- command-independent inputs, a chunk at a time --------------------------------

    def _maps(self, stage_t: Array) -> tuple[Array, Array]:
        """Sub-step maps (C, n, 4, 4), (C, n, 4, 6) at stage times (C, n, 3); built once for constant masses."""
        s, (C, n) = self.setup, stage_t.shape[:2]
        if self._const_masses:
            if self._const_maps is None:
                ms0, mu0 = s.masses.at(stage_t[0])
                one = frame_maps(self.v, ms0, mu0, self.h)
                self._const_maps = one.M, one.G
            M1, G1 = self._const_maps
            return np.broadcast_to(M1, (C, n, 4, 4)), np.broadcast_to(G1, (C, n, 4, 6))
        ms_s, mu_s = s.masses.at(stage_t.reshape(-1, 3))
        maps = frame_maps(self.v, ms_s, mu_s, self.h)
        return maps.M.reshape(C, n, 4, 4), maps.G.reshape(C, n, 4, 6)

    def _stages(self, k0: int) -> Iterator[_Chunk | None]:
        """Build the chunk starting at frame ``k0``; yields None between stages, the chunk last."""
        s, n, C = self.setup, self._sub.size, self.chunk
        frames = self.t0 + (k0 + np.arange(C)) * s.period  # the same sums as self.t per frame
        starts: Array = frames[:, None] + self._sub * self.h  # (C, n)
        stage_t = starts[..., None] + self.h * STAGES  # (C, n, 3)
        ends = (self.t0 + (k0 + 1 + np.arange(C)) * s.period).astype(np.float64)
        ms_end, mu_end = s.masses.at(ends)
        c = _Chunk(k0, stage_t, stage_t - s.delay.at(stage_t), s.fault.at(stage_t), ms_end, mu_end)
        yield None
        w = s.road.stage_velocity(starts.reshape(-1), self.h)  # (C n, 3, L or 1)
        yield None
        if self.kernel == "compiled":  # no maps: the kernel takes the masses themselves
            ms_s, mu_s = s.masses.at(stage_t)
            c.ims, c.imu = 1.0 / ms_s, 1.0 / mu_s
            c.w = np.ascontiguousarray(w.reshape(C, n, *w.shape[1:]))
            yield c
            return
        if self._const_masses:
            M, G = self._maps(stage_t)
        else:  # the costliest part: built a slice of frames per stage
            M, G = np.empty((C, n, 4, 4)), np.empty((C, n, 4, 6))
            step = max(1, MAP_SUBSTEPS_PER_STAGE // n)
            for lo in range(0, C, step):
                M[lo : lo + step], G[lo : lo + step] = self._maps(stage_t[lo : lo + step])
                yield None
        if not self._frame_kernel:
            c.M, c.G, c.w = M, G, w.reshape(C, n, *w.shape[1:])
            yield c
            return
        if self._const_masses:
            if self._const_frame is None:
                self._const_frame = compose(M[0], G[0])
            one = self._const_frame
            c.Phi, c.Gf = np.broadcast_to(one.Phi, (C, 4, 4)), np.broadcast_to(one.Gf, (C, *one.Gf.shape))
            Gw = one.Gw
        else:
            fm = yield from _compose_in_stages(M, G)
            c.Phi, c.Gf, Gw = fm
        c.road = Gw @ w.reshape(C, 3 * n, w.shape[-1])  # (C, 4, L or 1)
        yield c

    def prepare(self) -> bool:
        """Run one stage of the next chunk's build (REAL-TIME caller: in the frame's slack).

        Returns whether there was work to do. Starts the build as soon as the current
        chunk is in use, so the next one is ready before its first frame.
        """
        if self._next is not None:
            return False
        if self._build is None:
            k0 = 0 if self._cur is None else self._cur.k0 + self.chunk
            self._build = self._stages(k0)
        done = next(self._build)
        if done is not None:
            self._next, self._build = done, None
        return True

    def _chunk_for_frame(self) -> _Chunk:
        c = self._cur
        if c is not None and c.k0 <= self.k < c.k0 + self.chunk:
            return c
        if self._next is None and c is not None:
            self.late_chunks += 1  # prepare() was not called often enough to finish it in time
        while self._next is None:
            self.prepare()
        nxt = self._next
        assert nxt is not None and nxt.k0 == self.k, "frames are advanced one by one"
        self._flush()
        self._cur, self._next = nxt, None
        self._rec_from = self._rec_n = 0
        return nxt

    def next_frame_determined(self) -> bool:
        """Whether no command that arrives from now on can change the next frame (REAL-TIME caller).

        True when the frame's inputs are built and every delay-line read of the frame
        (at t - d(t)) lies at or before the newest command sample, and no command
        timeout can begin inside it: a newer sample only changes reads after the newest
        one (the line holds the last value beyond it), and a command resets the
        timeout, so the frame's result is then final. The bus plant advances such a
        frame ahead of its tick, in the slack; the physics are identical either way.
        """
        c = self._cur if self._cur is not None and self._cur.k0 <= self.k < self._cur.k0 + self.chunk else self._next
        if c is None or c.k0 > self.k:
            return False
        act = self.actuator
        newest = act.line.last_time
        j = self.k - c.k0
        if newest is None or act.timed_out or float(c.sent[j].max()) > newest:
            return False
        tmo = act.config.cmd_timeout
        return tmo is None or float(c.stage_t[j].max()) <= act.last_valid + tmo

    # --- one frame ----------------------------------------------------------------------

    def advance(self) -> None:
        """Integrate from :attr:`t` to :attr:`t` + period with the commands the actuator holds."""
        c = self._chunk_for_frame()
        j = self.k - c.k0
        f = self.actuator.applied_from(c.stage_t[j], c.sent[j], c.gain[j])  # (n, 3, L)
        if c.ims is not None and c.imu is not None and c.w is not None:
            self.x = compiled.frame(self.x, np.ascontiguousarray(f), c.w[j], c.ims[j], c.imu[j], self.h, self._veh)
        elif c.Phi is not None and c.Gf is not None and c.road is not None:
            self.x = c.Phi[j] @ self.x + c.Gf[j] @ f.reshape(-1, self.lanes) + c.road[j]
        else:
            assert c.M is not None and c.G is not None and c.w is not None
            self.x = propagate(self.x, FrameMaps(c.M[j], c.G[j]), f, c.w[j])
        self.k += 1
        self.t = self.t0 + self.k * self.setup.period  # no accumulated rounding
        self.force = f[-1, -1]
        self.ms, self.mu = float(c.ms_end[j]), float(c.mu_end[j])
        self._rec_x[j] = self.x
        self._rec_f[j] = self.force
        self._rec_n = j + 1

    @property
    def accel(self) -> Array:
        """Body acceleration z1 (eq. 5) at the end of the last frame, per lane."""
        return acceleration(self.v, self.x, self.force, self.ms)

    @property
    def metrics(self) -> Metrics:
        """The run's metrics over every frame so far."""
        self._flush()
        return self._metrics

    def _flush(self) -> None:
        """Add the recorded frames of the current chunk to the metrics (vectorised over them)."""
        a, b, c = self._rec_from, self._rec_n, self._cur
        if b <= a or c is None:
            return
        x, f = np.moveaxis(self._rec_x[a:b], 1, 0), self._rec_f[a:b]  # (4, N, L), (N, L)
        ms, mu = c.ms_end[a:b, None], c.mu_end[a:b, None]
        v = self.v
        self._metrics.add_many(acceleration(v, x, f, ms), x[0], x[0] / v.zmax, tire_load_ratio(v, x, ms, mu), f)
        self._rec_from = b

    @property
    def delay_now(self) -> float:
        return float(self.setup.delay.at(np.array(self.t)))

    @property
    def fault_now(self) -> float:
        return float(self.setup.fault.at(np.array(self.t)))
