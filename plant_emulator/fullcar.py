"""The full vehicle offline: roads per wheel track, four corner controllers, the compiled 7-DOF loop.

* :func:`track_roads` — the road under each wheel. Left and right tracks are ISO 8608
  roads of the same class with a stated coherence; the rear wheels see the front's
  road delayed by wheelbase / speed.
* :func:`simulate` — one run of four decentralised corner controllers (or a passive
  car), each corner with its own actuator delay, lag, limit and fault, in the numba
  kernel of :mod:`plant_emulator._jit_full` (the ``fast`` extra).
* :func:`iso2631_weight` — ISO 2631-1 frequency weightings (Wk vertical, We rotational)
  for the comfort figures.

Coherence of the two tracks. Per frequency, the right track's velocity is
``gamma(f) W_L(f) + sqrt(1 - gamma(f)^2) W_I(f)`` with ``W_I`` an independent draw, so both
tracks keep the ISO spectrum and their coherence is ``gamma^2``, with
``gamma(n) = exp(-n / n_gamma)`` in spatial frequency n = f / V. The default
``n_gamma`` = :data:`COHERENCE_N` = 0.15 1/m: coherence 0.26 at n = 0.1 1/m (10 m waves),
0.02 at 0.3 1/m (3.3 m), i.e. long waves lift both sides, short waves roll the body.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from plant_emulator.roads import ISO_GRADES, LOW_CUT_N, RoadError, high_passed, iso_sigma
from qcar_model.comfort import WEIGHTINGS, weighting_tf
from qcar_model.fullcar import CORNERS, FullVehicle, block_diagonal
from qcar_model.membership import memberships

Array = NDArray[np.float64]
__all__ = ["WEIGHTINGS", "weighting_tf"]  # re-exported: the weightings live in qcar_model.comfort

#: Spatial frequency (1/m) at which the left/right coherence amplitude has fallen to 1/e.
COHERENCE_N = 0.15
#: Road samples per second (as :func:`plant_emulator.roads.iso_road`).
ROAD_DT = 1e-3
INSTALL_HINT = "pip install 'qcar[fast]'"


class FullCarError(ValueError):
    """A full-vehicle run is set up wrongly; the message names the field."""


def _jit() -> ModuleType:
    try:
        from plant_emulator import _jit_full
    except ImportError:
        raise FullCarError(f"the full vehicle runs in the compiled kernel, which needs numba: {INSTALL_HINT}") from None
    return _jit_full


def coherent_pair(n: int, sigma: float, seed: int, gamma: Array) -> tuple[Array, Array]:
    """Two white sequences of standard deviation ``sigma`` whose coherence at FFT bin k is ``gamma[k]**2``."""
    rng = np.random.default_rng(seed)
    left = rng.normal(0.0, sigma, n)
    other = rng.normal(0.0, sigma, n)
    spec_l, spec_o = np.fft.rfft(left), np.fft.rfft(other)
    right = np.fft.irfft(gamma * spec_l + np.sqrt(1.0 - gamma**2) * spec_o, n)
    return np.asarray(left, dtype=float), np.asarray(right, dtype=float)


def track_roads(vehicle: FullVehicle, kind: str, speed: float, duration: float, h: float, seed: int = 0,
                grade: str = "C", coherence_n: float = COHERENCE_N, bump_height: float = 0.05,
                bump_length: float = 2.0, bump_start: float = 1.0, bump_side: str = "both") -> Array:
    """The road velocity under each wheel, the mean over each sub-step of length ``h``: (steps, 4).

    ``kind`` ``iso``: ISO 8608 class ``grade`` (physical convention, low-frequency cut-off as
    the quarter car), left and right tracks with coherence ``exp(-n / coherence_n)^2``.
    ``kind`` ``bump``: one cosine bump (eq. 39) of ``bump_height`` and ``bump_length`` met by
    the front axle at ``bump_start`` s, on ``bump_side`` ``both``, ``left`` or ``right``.
    """
    if speed <= 0 or duration <= 0 or h <= 0:
        raise FullCarError("road: 'speed', 'duration' and the step must be > 0")
    steps = round(duration / h)
    t = h * np.arange(steps + 1)
    lag = vehicle.wheelbase / speed
    if kind == "iso":
        if grade not in ISO_GRADES:
            raise RoadError(f"road: grade must be one of {''.join(ISO_GRADES)}, got {grade!r}")
        if not coherence_n > 0:
            raise FullCarError(f"road: coherence_n must be > 0 (1/m), got {coherence_n!r}")
        n = math.ceil((duration + lag) / ROAD_DT) + 1
        f = np.fft.rfftfreq(n, ROAD_DT)
        wl, wr = coherent_pair(n, iso_sigma(ISO_GRADES[grade], speed, ROAD_DT), seed,
                               np.exp(-f / (coherence_n * speed)))
        z = high_passed(np.column_stack([wl, wr]), ROAD_DT, 2.0 * math.pi * LOW_CUT_N * speed)
        tr = ROAD_DT * np.arange(n + 1)

        def height(side: int, tq: Array) -> Array:
            return np.interp(tq, tr, z[:, side], left=0.0)
    elif kind == "bump":
        if bump_side not in ("both", "left", "right"):
            raise FullCarError(f"road: bump_side must be both, left or right, got {bump_side!r}")
        on = {"both": (1.0, 1.0), "left": (1.0, 0.0), "right": (0.0, 1.0)}[bump_side]
        span = bump_length / speed

        def height(side: int, tq: Array) -> Array:
            s = np.clip(tq - bump_start, 0.0, span)
            return on[side] * 0.5 * bump_height * (1.0 - np.cos(2.0 * math.pi * s / span))
    else:
        raise FullCarError(f"road: kind must be iso or bump, got {kind!r}")
    cols = []
    for c in range(4):
        side = c % 2  # FL, RL left; FR, RR right
        zc = height(side, t - (lag if c >= 2 else 0.0))
        cols.append(np.diff(zc) / h)
    return np.column_stack(cols)


@dataclass(frozen=True)
class CornerActuator:
    """One corner's actuator: delay (s), first-order lag (s), force limit (N) and effectiveness steps."""

    delay: float = 0.0
    lag_tau: float = 0.0
    limit: float = math.inf
    fault: tuple[tuple[float, float], ...] = ((0.0, 1.0),)  # (from time s, m_a), the first at 0

    def check(self, corner: str) -> None:
        if not (math.isfinite(self.delay) and 0.0 <= self.delay <= 1.0):
            raise FullCarError(f"{corner}.delay: must be in [0, 1] s, got {self.delay!r}")
        if not (math.isfinite(self.lag_tau) and self.lag_tau >= 0.0):
            raise FullCarError(f"{corner}.lag_tau: must be >= 0 s, got {self.lag_tau!r}")
        if not self.limit > 0:
            raise FullCarError(f"{corner}.limit: must be > 0 N, got {self.limit!r}")
        times = [t for t, _ in self.fault]
        if not self.fault or times[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(times)):
            raise FullCarError(f"{corner}.fault: steps must start at 0 s and increase, got {self.fault!r}")
        if not all(0.0 <= m <= 1.0 for _, m in self.fault):
            raise FullCarError(f"{corner}.fault: m_a must be in [0, 1], got {self.fault!r}")


@dataclass
class FullResult:
    """One run: traces at frame ends and the per-corner figures."""

    period: float
    body_acc: Array  # (frames, 3): heave m/s^2, pitch and roll rad/s^2
    corner: Array  # (frames, 4, 3): stroke / zmax, dynamic tyre load / static, applied force N
    limited: Array  # (4,) force samples cut by each corner's limit
    seconds: float = 0.0  # wall time of the kernel
    figures: dict[str, float] = field(default_factory=dict)

    def scores(self) -> dict[str, float]:
        """RMS and ISO 2631-1 weighted RMS of heave, pitch, roll accelerations; per corner RMS and peaks."""
        fs = 1.0 / self.period
        out: dict[str, float] = {}
        for i, (name, weighting) in enumerate((("heave", "Wk"), ("pitch", "We"), ("roll", "We"))):
            a = self.body_acc[:, i]
            out[f"{name}_rms"] = float(np.sqrt(np.mean(a**2)))
            out[f"{name}_w_rms"] = float(np.sqrt(np.mean(iso2631_weight(a, fs, weighting) ** 2)))
        for c, name in enumerate(CORNERS):
            s, t, f = self.corner[:, c, 0], self.corner[:, c, 1], self.corner[:, c, 2]
            out[f"{name}_stroke_rms"] = float(np.sqrt(np.mean(s**2)))
            out[f"{name}_stroke_peak"] = float(np.max(np.abs(s)))
            out[f"{name}_tyre_rms"] = float(np.sqrt(np.mean(t**2)))
            out[f"{name}_tyre_peak"] = float(np.max(np.abs(t)))
            out[f"{name}_force_rms"] = float(np.sqrt(np.mean(f**2)))
        return out


@dataclass(frozen=True)
class KernelInputs:
    """The vehicle and its actuators as the kernels take them (plain arrays)."""

    P: Array  # (4, 3) corner map
    par: Array  # (6, 4): [1/ms, 1/iy, 1/ix, 0], 1/mu, ks, cs, kt, ct per corner
    delay: Array
    lag_tau: Array
    limit: Array
    ft: Array  # (4, steps) fault step times, inf-padded
    fg: Array  # (4, steps) effectiveness from each step on
    static_tyre: Array  # (4,) static tyre loads, N

    @classmethod
    def of(cls, vehicle: FullVehicle, actuators: list[CornerActuator]) -> KernelInputs:
        if len(actuators) != 4:
            raise FullCarError(f"actuators: one per corner ({', '.join(CORNERS)}), got {len(actuators)}")
        for a, name in zip(actuators, CORNERS, strict=True):
            a.check(name)
        par = np.zeros((6, 4))
        par[0, :3] = 1.0 / vehicle.ms, 1.0 / vehicle.iy, 1.0 / vehicle.ix
        par[1] = 1.0 / vehicle.per_corner("mu")
        for r, key in enumerate(("ks", "cs", "kt", "ct"), start=2):
            par[r] = vehicle.per_corner(key)
        nf = max(len(a.fault) for a in actuators)
        ft = np.full((4, nf), np.inf)
        fg = np.zeros((4, nf))
        for c, a in enumerate(actuators):
            for i, (t, m) in enumerate(a.fault):
                ft[c, i], fg[c, i] = t, m
            fg[c, len(a.fault):] = a.fault[-1][1]
        return cls(vehicle.corner_map(), par, np.array([a.delay for a in actuators]),
                   np.array([a.lag_tau for a in actuators]), np.array([a.limit for a in actuators]), ft, fg,
                   vehicle.static_sprung_loads() + vehicle.per_corner("mu") * vehicle.g)


def corner_gain(gains: Array, ms_min: float, ms_max: float, mu_min: float, mu_max: float,
                ms: float, mu: float) -> Array:
    """The PDC law's gain (eq. 11) at constant masses: ``sum_j h_j K_j`` (1 x 4)."""
    h = memberships(ms, mu, ms_min, ms_max, mu_min, mu_max).h
    return np.asarray(sum(hj * gains[j] for j, hj in enumerate(h)), dtype=float)


def simulate(vehicle: FullVehicle, w: Array, gains: Array | None, actuators: list[CornerActuator],
             period: float = 1e-3, nsub: int = 2) -> FullResult:
    """One full-vehicle run from rest on road velocities ``w`` ((frames * nsub, 4), :func:`track_roads`).

    ``gains``: (4, 4), each corner's law on its own quarter-car state; or (4, 16), a vehicle law on the four
    corners' states side by side (FL, FR, RL, RR, as the four STATE frames); or ``None`` for the passive car.
    """
    import time

    jit = _jit()
    kin = KernelInputs.of(vehicle, actuators)
    if w.ndim != 2 or w.shape[1] != 4 or w.shape[0] % nsub:
        raise FullCarError(f"road: need (frames * {nsub}, 4) sub-step velocities, got {w.shape}")
    frames = w.shape[0] // nsub
    K = np.zeros((4, 4)) if gains is None else np.asarray(gains, dtype=float)
    if K.shape not in ((4, 4), (4, 16)) or not np.all(np.isfinite(K)):
        raise FullCarError(f"gains: need four finite rows of four (a law per corner) or of sixteen (a vehicle law), "
                           f"got shape {K.shape}")
    if K.shape == (4, 4):
        K = block_diagonal(K)
    K = np.ascontiguousarray(K)
    s = np.zeros(18)
    body = np.zeros((frames, 3))
    corner = np.zeros((frames, 4, 3))
    limited = np.zeros(4)
    t0 = time.perf_counter()
    jit.closed_loop(frames, period, nsub, s, kin.P, kin.par, K, kin.delay, kin.lag_tau, kin.limit, kin.ft, kin.fg,
                    np.ascontiguousarray(w), vehicle.zmax, kin.static_tyre, body, corner, limited)
    return FullResult(period, body, corner, limited, time.perf_counter() - t0)


def iso2631_weight(a: Array, fs: float, name: str) -> Array:
    """``a`` sampled at ``fs`` Hz, weighted by ISO 2631-1's ``name`` (the bilinear transform of :func:`weighting_tf`;
    at 1 kHz its warping moves the 100 Hz band edge by 3 %, far above the body's modes)."""
    from scipy.signal import bilinear, lfilter

    num, den = weighting_tf(name)
    b, d = bilinear(num, den, fs)
    return np.asarray(lfilter(b, d, a), dtype=float)


def corner_gains(vehicle: FullVehicle, paths: list[str]) -> Array:
    """The four corners' gains (4, 4) from gains files, one per corner (FL, FR, RL, RR) or one per axle
    (front, rear): each file's PDC law at the middle of its own premise ranges."""
    from qcar_model.gainsfile import load_gains

    if len(paths) == 2:
        paths = [paths[0], paths[0], paths[1], paths[1]]
    if len(paths) != 4:
        raise FullCarError(f"gains: one file per corner or per axle, got {len(paths)}")
    rows = []
    for p in paths:
        g = load_gains(p)
        v = g.vehicle
        rows.append(corner_gain(g.gains, v.ms_min, v.ms_max, v.mu_min, v.mu_max,
                                (v.ms_min + v.ms_max) / 2, (v.mu_min + v.mu_max) / 2))
    return np.array(rows)


@dataclass(frozen=True)
class FullScenario:
    """A full-vehicle run: the road under the four wheels, the corners' actuators, length and speed."""

    name: str
    road: str = "iso"  # iso or bump (track_roads)
    grade: str = "C"
    seed: int = 10
    bump_side: str = "both"
    duration: float = 10.0
    speed: float = 35 / 3.6
    actuators: tuple[CornerActuator, ...] = ()
    cmd_timeout: float = 0.02  # s without a valid command: the corner's force is zero (bus runs)
    coherence_n: float = COHERENCE_N  # 1/m: the left and right tracks' coherence length scale
    bump_height: float = 0.05
    bump_length: float = 2.0
    bump_start: float = 1.0
    source: str = ""  # the file it was read from

    def roads(self, vehicle: FullVehicle, h: float) -> Array:
        return track_roads(vehicle, self.road, self.speed, self.duration, h, seed=self.seed, grade=self.grade,
                           coherence_n=self.coherence_n, bump_height=self.bump_height,
                           bump_length=self.bump_length, bump_start=self.bump_start, bump_side=self.bump_side)

    def corner_actuators(self) -> list[CornerActuator]:
        return list(self.actuators) if self.actuators else [default_actuator() for _ in CORNERS]


def default_actuator(fault: tuple[tuple[float, float], ...] = ((0.0, 1.0),)) -> CornerActuator:
    """Every corner's actuator in the shipped full-vehicle scenarios: 5 ms delay, 2 ms lag, 8 kN limit."""
    return CornerActuator(delay=0.005, lag_tau=0.002, limit=8000.0, fault=fault)
