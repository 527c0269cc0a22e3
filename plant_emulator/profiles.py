"""Time profiles of the scenario: masses ms(t), mu(t), actuator delay d(t), fault m_a(t).

Every profile is a small object with a vectorised method of time (s). They are pure:
random profiles draw everything from their seed at construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class ProfileError(ValueError):
    """A profile's parameters are invalid; the message names the field."""


def _table(times: list[float] | Array, values: Array, what: str) -> tuple[Array, Array]:
    t = np.asarray(times, dtype=float)
    y = np.asarray(values, dtype=float)
    if t.ndim != 1 or t.size == 0 or y.shape[0] != t.size:
        raise ProfileError(f"{what}: times and values must be equally long, non-empty lists")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ProfileError(f"{what}: NaN or inf in the table")
    if np.any(np.diff(t) <= 0):
        raise ProfileError(f"{what}: times must be strictly increasing")
    return t, y


# --- masses -----------------------------------------------------------------------


@dataclass(frozen=True)
class Masses:
    """ms(t) = ms0 + ms_amp sin(ms_freq t), mu(t) = mu0 + mu_amp cos(mu_freq t) (kg).

    The paper's profile (Section V) is ms0 = 973, ms_amp = 100, mu0 = 114, mu_amp = 10,
    both frequencies 1 rad/s; amplitudes 0 give constant masses.
    """

    ms0: float = 973.0
    ms_amp: float = 100.0
    mu0: float = 114.0
    mu_amp: float = 10.0
    ms_freq: float = 1.0
    mu_freq: float = 1.0

    def __post_init__(self) -> None:
        if not (self.ms0 - abs(self.ms_amp) > 0 and self.mu0 - abs(self.mu_amp) > 0):
            raise ProfileError("masses: ms and mu must stay positive")

    def at(self, t: Array) -> tuple[Array, Array]:
        t = np.asarray(t, dtype=float)
        return self.ms0 + self.ms_amp * np.sin(self.ms_freq * t), self.mu0 + self.mu_amp * np.cos(self.mu_freq * t)


@dataclass(frozen=True)
class MassTable:
    """Masses interpolated linearly from a table (t, ms, mu); held beyond its ends."""

    t: Array
    ms: Array
    mu: Array

    @classmethod
    def from_lists(cls, t: list[float], ms: list[float], mu: list[float]) -> MassTable:
        if not len(t) == len(ms) == len(mu):
            raise ProfileError("masses table: 't', 'ms' and 'mu' must be equally long")
        tt, m = _table(t, np.column_stack([ms, mu]), "masses table")
        if np.any(m <= 0):
            raise ProfileError("masses table: masses must be positive")
        return cls(tt, m[:, 0], m[:, 1])

    def at(self, t: Array) -> tuple[Array, Array]:
        return np.interp(t, self.t, self.ms), np.interp(t, self.t, self.mu)


MassProfile = Masses | MassTable


# --- delay ------------------------------------------------------------------------


@dataclass(frozen=True)
class Delay:
    """d(t) = d0 + amp sin(omega t) (s); the paper's is 5 + 5 sin(t/50) ms."""

    d0: float = 0.005
    amp: float = 0.005
    omega: float = 1.0 / 50.0

    def __post_init__(self) -> None:
        if self.d0 - abs(self.amp) < 0:
            raise ProfileError("delay: d(t) must stay >= 0 (d0 >= |amp|)")

    @property
    def max(self) -> float:
        return self.d0 + abs(self.amp)

    def at(self, t: Array) -> Array:
        d: Array = self.d0 + self.amp * np.sin(self.omega * np.asarray(t, dtype=float))
        return d


@dataclass(frozen=True)
class DelayTable:
    """Delay interpolated linearly from a table (t, d) in seconds; held beyond its ends."""

    t: Array
    d: Array

    @classmethod
    def from_lists(cls, t: list[float], d: list[float]) -> DelayTable:
        tt, dd = _table(t, np.asarray(d, dtype=float), "delay table")
        if np.any(dd < 0):
            raise ProfileError("delay table: delays must be >= 0")
        return cls(tt, dd)

    @property
    def max(self) -> float:
        return float(np.max(self.d))

    def at(self, t: Array) -> Array:
        return np.interp(t, self.t, self.d)


DelayProfile = Delay | DelayTable


# --- fault ------------------------------------------------------------------------


#: Step of a ramp fault (s): m_a is piecewise constant, so a ramp is a staircase this fine ...
RAMP_STEP_S = 0.01
#: ... with at most this many steps (a ramp over days takes coarser ones).
RAMP_STEPS_MAX = 100_000


@dataclass(frozen=True)
class Fault:
    """Actuator effectiveness m_a(t), piecewise constant: ``gains[i]`` from ``times[i]`` on.

    ``times[0]`` must be 0. A constant fault is one entry, a step at t_f is two,
    total failure is m_a = 0. Use :meth:`random` for a random profile in [lo, hi].
    """

    times: tuple[float, ...] = (0.0,)
    gains: tuple[float, ...] = (1.0,)
    _t: Array = field(init=False, repr=False, compare=False)
    _g: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.times) != len(self.gains) or not self.times or self.times[0] != 0.0:
            raise ProfileError("fault: 'times' and 'gains' must be equally long and start at t = 0")
        t, g = _table(list(self.times), np.asarray(self.gains, dtype=float), "fault")
        if np.any(g < 0) or np.any(g > 1):
            raise ProfileError("fault: every m_a must be in [0, 1]")
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_g", g)

    @classmethod
    def constant(cls, m_a: float) -> Fault:
        return cls((0.0,), (float(m_a),))

    @classmethod
    def step(cls, t_f: float, before: float, after: float) -> Fault:
        if t_f <= 0:
            return cls.constant(after)
        return cls((0.0, float(t_f)), (float(before), float(after)))

    @classmethod
    def ramp(cls, t_start: float, t_end: float, before: float, after: float) -> Fault:
        """``before`` until ``t_start``, then linear to ``after`` at ``t_end`` in steps of :data:`RAMP_STEP_S`.

        A ramp longer than :data:`RAMP_STEPS_MAX` steps takes coarser steps; ``t_end == t_start`` is a step.
        """
        if not (0 <= t_start <= t_end):
            raise ProfileError("fault ramp: need 0 <= t_start <= t_end")
        if t_end == t_start:
            return cls.step(t_start, before, after)
        n = min(RAMP_STEPS_MAX, max(1, math.ceil((t_end - t_start) / RAMP_STEP_S - 1e-9)))
        times = [0.0] if t_start > 0 else []
        gains = [float(before)] if t_start > 0 else []
        for i in range(1, n + 1):  # each step takes the value at its end: the ramp reaches `after` at t_end
            times.append(t_start + (i - 1) * (t_end - t_start) / n)
            gains.append(before + (after - before) * i / n)
        return cls(tuple(times), tuple(gains))

    @classmethod
    def random(cls, lo: float, hi: float, hold: float, duration: float, seed: int) -> Fault:
        """A new uniform draw in [lo, hi] every ``hold`` seconds, from ``seed``."""
        if not (0 <= lo <= hi <= 1) or hold <= 0:
            raise ProfileError("fault random: need 0 <= lo <= hi <= 1 and hold > 0")
        n = max(1, math.ceil(duration / hold))
        g = np.random.default_rng(seed).uniform(lo, hi, n)
        return cls(tuple(float(i * hold) for i in range(n)), tuple(float(x) for x in g))

    @property
    def bounds(self) -> tuple[float, float]:
        return float(np.min(self._g)), float(np.max(self._g))

    def at(self, t: Array) -> Array:
        idx = np.searchsorted(self._t, np.asarray(t, dtype=float), side="right") - 1
        return self._g[np.clip(idx, 0, None)]
