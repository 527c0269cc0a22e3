"""The compiled kernel (numba, the optional ``fast`` extra): the plant's frame and the whole offline loop.

Two entry points, both the RK4 scheme of :mod:`plant_emulator.physics` written on the
state (no matrices), so they differ from the numpy kernels only in rounding
(``tests/test_plant_kernels.py`` holds them to the sub-step reference):

* :func:`frame` integrates one bus frame for given stage inputs (applied force, road
  velocity, masses): what the real-time plant calls per frame. The actuator stays the
  Python :class:`~plant_emulator.actuator.Actuator` (commands arrive from the bus).
* :func:`closed_loop` runs a whole offline run of PDC (eq. 11) or passive lanes,
  controller, delay line, lag, fault, limit, profiles and metrics included. The
  sinusoidal profiles are evaluated at a frame's 2n + 1 stage points by rotation from
  one exact sin/cos per frame (error a few ulp); the rest walks its tables with cursors.

numba is imported only here and only when asked for (:func:`available`). The first
call in a process loads the machine code cached beside the module (compiled once,
~10 s here, on the first use after an install); :func:`warm_up` does that before a
real-time loop starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant_emulator.profiles import Delay, DelayTable, Fault, Masses, MassTable
from plant_emulator.roads import BumpRoad, PiecewiseRoad, SineRoad
from qcar_model.vehicle import Vehicle

Array = NDArray[np.float64]

#: What to install for this kernel.
INSTALL_HINT = "pip install 'qcar[fast]'"


@cache
def _jit() -> ModuleType | None:
    try:
        from plant_emulator import _jit as jit
    except ImportError:  # numba (or its llvmlite) missing or broken for this Python
        return None
    return jit


def available() -> bool:
    """Whether numba can be imported (the ``fast`` extra is installed)."""
    return _jit() is not None


def _kernels() -> ModuleType:
    jit = _jit()
    if jit is None:
        raise RuntimeError(f"the compiled kernel needs numba: {INSTALL_HINT}")
    return jit


def vehicle_params(v: Vehicle) -> Array:
    """The vehicle as the kernels take it: [ks, cs, kt, ct, g, zmax]."""
    return np.array([v.ks, v.cs, v.kt, v.ct, v.g, v.zmax])


def frame(x: Array, f: Array, w: Array, ims: Array, imu: Array, h: float, veh: Array) -> Array:
    """One frame of ``n`` RK4 sub-steps for lanes ``x`` (4, L); returns the new state.

    ``f`` (n, 3, L) applied force and ``w`` (n, 3, L or 1) road velocity at each
    sub-step's start, middle and end; ``ims``, ``imu`` (n, 3) the inverse masses there.
    """
    out: Array = _kernels().rk4_frame(x, f, w, ims, imu, h, veh)
    return out


def warm_up(lanes: int = 1, n: int = 10) -> None:
    """Load (or compile) :func:`frame` now, not in a real-time loop's first frame."""
    frame(np.zeros((4, lanes)), np.zeros((n, 3, lanes)), np.zeros((n, 3, 1)), np.ones((n, 3)), np.ones((n, 3)),
          1e-4, np.ones(6))


def compile_all() -> float:
    """Load (or, on the first use after an install, compile and cache) every kernel; returns the seconds taken.

    Calls each kernel once on a tiny problem with the argument types the real calls use.
    """
    import time

    t = time.monotonic()
    warm_up()
    z2 = np.zeros((2, 1))
    _kernels().closed_loop(2, 0.0, 1e-3, 10, np.ones(6), np.zeros((4, 1)), np.zeros((1, 4, 4)),
                           np.array([[1.0, 2.0, 1.0, 2.0]]), 0, np.ones(6), np.zeros((3, 1)), 0, np.zeros(3), z2,
                           np.array([[0.0], [1.0]]), 2, z2, np.array([0.0, 1.0]), z2, math.inf, 0.0, 1.0,
                           np.zeros((4, 1)), np.zeros((4, 1)), np.zeros(1, dtype=np.int64), False,
                           np.zeros((0, 4, 1)), np.zeros((0, 1)), np.zeros((0, 1)))
    return time.monotonic() - t


@dataclass(frozen=True)
class LoopResult:
    """What :func:`closed_loop` returns: sums of squares and peaks per lane, counts, the optional trace."""

    frames: int
    sq: Array  # (4, L): accel, stroke, tyre ratio, force
    pk: Array  # (4, L): accel, stroke ratio, tyre ratio, force
    clamps: NDArray[np.int64]  # (L,) frames whose masses were outside the lane's premise range
    limited: int
    x: Array  # (4, L) final state
    trace: dict[str, Array] | None


def unsupported(setup: Any) -> str | None:
    """Why :func:`closed_loop` cannot run ``setup`` (a :class:`~plant_emulator.sim.Setup`), or None."""
    tmo = setup.actuator.cmd_timeout
    if tmo is not None and not tmo > setup.period * (1 + 1e-9):
        return "a command timeout shorter than the period"  # offline commands come every frame
    if not isinstance(setup.road, (SineRoad, BumpRoad, PiecewiseRoad)):
        return f"road {type(setup.road).__name__}"
    return None


def _pack_profiles(setup: Any) -> tuple[Any, ...]:
    none2 = np.zeros((2, 1))
    m = setup.masses
    if isinstance(m, Masses):
        mass: tuple[Any, ...] = (0, np.array([m.ms0, m.ms_amp, m.mu0, m.mu_amp, m.ms_freq, m.mu_freq]),
                                 np.zeros((3, 1)))
    elif isinstance(m, MassTable):
        mass = (1, np.zeros(6), np.vstack([m.t, m.ms, m.mu]).astype(float))
    else:
        raise TypeError(f"masses {type(m).__name__}")
    d = setup.delay
    if isinstance(d, Delay):
        delay: tuple[Any, ...] = (0, np.array([d.d0, d.amp, d.omega]), none2)
    elif isinstance(d, DelayTable):
        delay = (1, np.zeros(3), np.vstack([d.t, d.d]).astype(float))
    else:
        raise TypeError(f"delay {type(d).__name__}")
    fault: Fault = setup.fault
    ftab = np.vstack([np.asarray(fault.times, dtype=float), np.asarray(fault.gains, dtype=float)])
    r = setup.road
    empty_t, empty_z = np.zeros(2), np.zeros((2, 1))
    if isinstance(r, SineRoad):
        road: tuple[Any, ...] = (0, np.array([r.amplitudes, r.omegas], dtype=float).reshape(2, -1), empty_t, empty_z)
    elif isinstance(r, BumpRoad):
        road = (1, np.array([[r.height, r.length, r.speed, r.start]]), empty_t, empty_z)
    else:
        road = (2, np.zeros((2, 1)), np.ascontiguousarray(r.times, dtype=float),
                np.ascontiguousarray(r.zr, dtype=float))
    return (*mass, *delay, ftab, *road)


def road_lanes(setup: Any) -> int:
    lanes: int = setup.road.lanes
    return lanes


def closed_loop(setup: Any, gains: Array, ranges: Array, trace: bool = False) -> LoopResult:
    """Run ``setup`` with one PDC law per lane (``gains`` (L, 4, 4), premise ``ranges`` (L, 4)).

    Passive lanes are zero gains. The road has 1 or L lanes. See the module docstring.
    """
    jit = _kernels()
    reason = unsupported(setup)
    if reason is not None:
        raise ValueError(f"the compiled closed loop does not support {reason}")
    L = gains.shape[0]
    if road_lanes(setup) not in (1, L):
        raise ValueError(f"road has {road_lanes(setup)} lanes, simulation {L}")
    frames, n = setup.frames, setup.steps
    x = np.zeros((4, L))
    sq, pk = np.zeros((4, L)), np.zeros((4, L))
    clamps = np.zeros(L, dtype=np.int64)
    tf = frames if trace else 0
    tr_x, tr_a, tr_f = np.zeros((tf, 4, L)), np.zeros((tf, L)), np.zeros((tf, L))
    lim = setup.actuator.force_limit
    limited = jit.closed_loop(frames, 0.0, setup.period, n, vehicle_params(setup.vehicle), x,
                              np.ascontiguousarray(gains, dtype=float), np.ascontiguousarray(ranges, dtype=float),
                              *_pack_profiles(setup), math.inf if lim is None else float(lim),
                              float(setup.actuator.lag_tau), float(setup.delay.max) + 1.0, sq, pk, clamps,
                              trace, tr_x, tr_a, tr_f)
    tr = None
    if trace:
        tr = {"t": setup.period * np.arange(1, frames + 1), "accel": tr_a, "x": tr_x, "force": tr_f}
    return LoopResult(frames, sq, pk, clamps, int(limited), x, tr)
