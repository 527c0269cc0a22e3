"""Road profiles zr(t) and their velocity w = zr' (the disturbance of eq. 2).

* :class:`SineRoad` — eq. (38), a sum of sines.
* :class:`BumpRoad` — eq. (39), one cosine bump of height A and length L at speed V.
* :class:`PiecewiseRoad` — zr linear between samples, so w is piecewise constant;
  ISO 8608 random roads (:func:`iso_road`) and CSV roads (:func:`csv_road`) are built
  on it. It holds several *lanes* (e.g. seeds or grades) side by side.

ISO 8608 random roads, eqs. (41)-(43). With the displacement PSD
Gq(n) = Gq(n0) (n/n0)^-2 and f = n V, the road velocity is white with one-sided PSD
Gw = 4 pi^2 Gq(n0) n0^2 V (eq. 43; the paper prints 4 pi). Two conventions:

``physical``
    A zero-order-hold white sequence at step dt with one-sided PSD Gw has variance
    Gw / (2 dt): the displacement PSD really is Gq(n0) (n/n0)^-2 below 1/(2 dt).
``paper``
    The scaling that reproduces the paper's Tables II-IV: w_k ~ N(0, Gw) drawn per
    1 ms step (:data:`PAPER_DT`), i.e. the physical road scaled down by
    sqrt(2 * PAPER_DT) = 0.0447 in amplitude. Verified by ``qcar-plant table``.

Low-frequency cut-off (both conventions). Integrated white velocity is a random walk:
its height drifts without bound (about 0.2 m over 20 s on class D), so peak stroke
and road-height figures would depend on the run's length. The usual remedy (e.g. the
filtered-white-noise road model) is a first-order high pass at the spatial frequency
n_c = :data:`LOW_CUT_N` = 0.011 1/m, i.e. f_c = n_c V in time::

    zr' = -2 pi n_c V zr + w,    Gq(n) = Gq(n0) n0^2 / (n^2 + n_c^2)

which is the ISO spectrum above ~3 n_c (< 5 % off at n >= 0.033 1/m, wavelengths
below 30 m) and flat below n_c. It is applied exactly on each step (zero-order-hold
w: zr_{k+1} = a zr_k + (1 - a)/alpha w_k, alpha = 2 pi n_c V, a = exp(-alpha dt)), after
the convention's scaling, so the ``paper`` road stays the physical one times
sqrt(2 PAPER_DT). ``low_cut = 0`` (scenario files, :func:`iso_road`) switches it off.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

N0 = 0.1  # reference spatial frequency, 1/m
#: ISO 8608 class roughness Gq(n0) in m^3 (geometric mean of each class). The paper
#: labels 16e-6, 64e-6, 256e-6, 1024e-6 as grades B-E; by ISO 8608 they are A-D.
ISO_GRADES = {g: 16e-6 * 4.0**i for i, g in enumerate("ABCDEFGH")}
#: Step at which the paper (our reading) drew one N(0, Gw) road-velocity sample.
PAPER_DT = 1e-3
CONVENTIONS = ("physical", "paper")
#: Low-frequency cut-off of the ISO road (spatial, 1/m): 0.011 1/m, a 91 m wavelength (0 switches it off).
LOW_CUT_N = 0.011
#: The paper's Section V speed, 35 km/h.
PAPER_SPEED = 35.0 / 3.6


class RoadError(ValueError):
    """A road definition is invalid; the message names the field or file."""


def road_velocity_psd(gq_n0: float, speed: float) -> float:
    """One-sided PSD of the road velocity, (m/s)^2/Hz, for roughness ``gq_n0`` (m^3) at ``speed`` (m/s)."""
    return 4.0 * math.pi**2 * gq_n0 * N0**2 * speed


def iso_sigma(gq_n0: float, speed: float, dt: float, convention: str = "physical") -> float:
    """Standard deviation of the white road-velocity samples at step ``dt``."""
    gw = road_velocity_psd(gq_n0, speed)
    if convention == "physical":
        return math.sqrt(gw / (2.0 * dt))
    if convention == "paper":
        return math.sqrt(gw * PAPER_DT / dt)
    raise RoadError(f"road convention must be one of {CONVENTIONS}, got {convention!r}")


def iso_road_velocity(gq_n0: float, speed: float, dt: float, n: int, seed: int,
                      convention: str = "physical") -> Array:
    """``n`` samples of white road velocity (m/s) at step ``dt``."""
    sigma = iso_sigma(gq_n0, speed, dt, convention)
    return np.random.default_rng(seed).normal(0.0, sigma, n)


@dataclass(frozen=True)
class SineRoad:
    """zr(t) = sum_k a_k sin(omega_k t); eq. (38) by default."""

    amplitudes: tuple[float, ...] = (0.0254, 0.005, 0.001)
    omegas: tuple[float, ...] = (2.0 * math.pi, 10.5 * math.pi, 21.5 * math.pi)
    lanes: int = 1

    def displacement(self, t: Array) -> Array:
        t = np.asarray(t, dtype=float)[..., None]
        return sum((a * np.sin(w * t) for a, w in zip(self.amplitudes, self.omegas, strict=True)),
                   np.zeros_like(t))

    def velocity(self, t: Array) -> Array:
        t = np.asarray(t, dtype=float)[..., None]
        return sum((a * w * np.cos(w * t) for a, w in zip(self.amplitudes, self.omegas, strict=True)),
                   np.zeros_like(t))

    def stage_velocity(self, t0: Array, h: float) -> Array:
        return self.velocity(np.asarray(t0)[:, None] + h * np.array([0.0, 0.5, 1.0]))


@dataclass(frozen=True)
class BumpRoad:
    """Eq. (39): zr = A/2 (1 - cos(2 pi V (t - t0) / L)) for 0 <= t - t0 <= L/V, else 0."""

    height: float = 0.05
    length: float = 6.0
    speed: float = PAPER_SPEED
    start: float = 0.0
    lanes: int = 1

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.speed > 0):
            raise RoadError("bump road: 'length' and 'speed' must be > 0")

    def _phase(self, t: Array) -> tuple[Array, NDArray[np.bool_]]:
        s = np.asarray(t, dtype=float)[..., None] - self.start
        inside = (s >= 0) & (s <= self.length / self.speed)
        return 2.0 * math.pi * self.speed / self.length * s, inside

    def displacement(self, t: Array) -> Array:
        ph, inside = self._phase(t)
        return np.where(inside, 0.5 * self.height * (1.0 - np.cos(ph)), 0.0)

    def velocity(self, t: Array) -> Array:
        ph, inside = self._phase(t)
        return np.where(inside, 0.5 * self.height * 2.0 * math.pi * self.speed / self.length * np.sin(ph), 0.0)

    def stage_velocity(self, t0: Array, h: float) -> Array:
        return self.velocity(np.asarray(t0)[:, None] + h * np.array([0.0, 0.5, 1.0]))


class PiecewiseRoad:
    """zr linear between samples ``zr[k]`` at ``times[k]`` (lanes side by side); w piecewise constant.

    Before the first and after the last sample the road is flat (w = 0). All RK4 stages
    of a sub-step take the *mean* road velocity over the sub-step, (zr(t + h) - zr(t)) / h:
    the road displacement is then integrated exactly whatever the sub-step is, longer
    than the road's sample step or not (taking w at one instant would skip samples).
    """

    def __init__(self, times: Array, zr: Array) -> None:
        t = np.asarray(times, dtype=float)
        z = np.asarray(zr, dtype=float)
        if z.ndim == 1:
            z = z[:, None]
        if t.ndim != 1 or t.size < 2 or z.shape[0] != t.size:
            raise RoadError("road table: need at least two (t, zr) samples of equal count")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(z))):
            raise RoadError("road table: NaN or inf")
        if np.any(np.diff(t) <= 0):
            raise RoadError("road table: times must be strictly increasing")
        self.times = t
        self.zr = z
        self.lanes = z.shape[1]
        self._w = np.vstack([np.zeros((1, self.lanes)), np.diff(z, axis=0) / np.diff(t)[:, None],
                             np.zeros((1, self.lanes))])

    @classmethod
    def from_velocity(cls, w: Array, dt: float, t0: float = 0.0) -> PiecewiseRoad:
        """A road whose velocity is ``w[k]`` (rows: steps, columns: lanes) on [t0 + k dt, t0 + (k+1) dt)."""
        w = np.asarray(w, dtype=float)
        if w.ndim == 1:
            w = w[:, None]
        zr = np.vstack([np.zeros((1, w.shape[1])), np.cumsum(w * dt, axis=0)])
        return cls(t0 + dt * np.arange(w.shape[0] + 1), zr)

    def _interval(self, t: Array) -> NDArray[np.intp]:
        return np.searchsorted(self.times, t, side="right")

    def velocity(self, t: Array) -> Array:
        out: Array = self._w[self._interval(np.asarray(t, dtype=float))]
        return out

    def displacement(self, t: Array) -> Array:
        """zr at times ``t`` (any shape), shape ``t.shape + (lanes,)``; held flat beyond the ends."""
        t = np.clip(np.asarray(t, dtype=float), self.times[0], self.times[-1])
        i = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.times.size - 2)
        frac = (t - self.times[i]) / (self.times[i + 1] - self.times[i])
        out: Array = self.zr[i] + frac[..., None] * (self.zr[i + 1] - self.zr[i])
        return out

    def stage_velocity(self, t0: Array, h: float) -> Array:
        t0 = np.asarray(t0, dtype=float)
        mean = (self.displacement(t0 + h) - self.displacement(t0)) / h  # (n, L)
        return np.repeat(mean[:, None, :], 3, axis=1)


Road = SineRoad | BumpRoad | PiecewiseRoad


def iso_road(gq_n0: float | list[float], speed: float, duration: float, seeds: list[int], dt: float = 1e-3,
             convention: str = "physical", low_cut: float = LOW_CUT_N) -> PiecewiseRoad:
    """ISO 8608 random roads, one lane per (roughness, seed) pair (roughness broadcast).

    ``low_cut``: the spatial cut-off n_c in 1/m (module docs; 0 for the pure random walk).
    """
    if speed <= 0 or duration <= 0 or dt <= 0:
        raise RoadError("iso road: 'speed', 'duration' and 'dt' must be > 0")
    if not (math.isfinite(low_cut) and low_cut >= 0):
        raise RoadError(f"iso road: 'low_cut' must be >= 0 (1/m), got {low_cut!r}")
    gqs = [gq_n0] * len(seeds) if isinstance(gq_n0, (int, float)) else list(gq_n0)
    if len(gqs) != len(seeds):
        raise RoadError("iso road: one roughness per seed")
    n = math.ceil(duration / dt - 1e-9)
    w = np.column_stack([iso_road_velocity(g, speed, dt, n, s, convention) for g, s in zip(gqs, seeds, strict=True)])
    if low_cut == 0:
        return PiecewiseRoad.from_velocity(w, dt)
    return PiecewiseRoad(np.asarray(dt * np.arange(n + 1), dtype=np.float64),
                         high_passed(w, dt, 2.0 * math.pi * low_cut * speed))


def high_passed(w: Array, dt: float, alpha: float) -> Array:
    """Heights of zr' = -alpha zr + w (w held over each step, exact per step), zr(0) = 0; rows: steps + 1."""
    a = math.exp(-alpha * dt)
    b = (1.0 - a) / alpha
    z = np.zeros((w.shape[0] + 1, w.shape[1]))
    for j in range(w.shape[1]):
        # a first-order recursion on Python floats, lane by lane: the same IEEE operations as a numpy row
        # update (bit for bit), without a numpy call per step (an hour at 1 kHz: 0.8 s, not 11 s)
        zk = 0.0
        col = [zk]
        for wk in w[:, j].tolist():
            zk = a * zk + b * wk
            col.append(zk)
        z[:, j] = col
    return z


def csv_road(path: str | Path) -> PiecewiseRoad:
    """A road from a CSV file with columns t (s), zr (m); a header line is allowed."""
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    except OSError as exc:
        raise RoadError(f"{p}: cannot read road file: {exc.strerror}") from None
    if rows and not _is_number(rows[0][0]):
        rows = rows[1:]
    try:
        data = np.array([[float(r[0]), float(r[1])] for r in rows])
    except (ValueError, IndexError):
        raise RoadError(f"{p}: every row must be 't, zr' with two numbers") from None
    if data.shape[0] < 2:
        raise RoadError(f"{p}: need at least two (t, zr) rows")
    try:
        return PiecewiseRoad(data[:, 0], data[:, 1])
    except RoadError as exc:
        raise RoadError(f"{p}: {exc}") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
