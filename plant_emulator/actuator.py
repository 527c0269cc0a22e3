"""The actuator between the bus and the physics: transport delay, lag, fault, limit, timeout.

The applied force at time t is::

    f(t) = limit( m_a(t) * lag( u(t - d(t)) ) )        (0 while the command has timed out)

``u`` is reconstructed from time-stamped command samples by :class:`DelayLine`
(linear interpolation between samples, the last sample held beyond the newest one,
0 before the first). The fault scales what the actuator produces now (for a
constant m_a this is the paper's u_f(t - d) = m_a u(t - d)). The optional force
limit is counted whenever it acts (never a silent clamp). Time is always passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from plant_emulator.profiles import DelayProfile, Fault

Array = NDArray[np.float64]

#: Width (s) of the edge from 0 to the first command after a timeout.
RESTART_EDGE = 1e-6


class DelayLine:
    """Time-stamped command samples for ``lanes`` lanes, read back at arbitrary (earlier) times.

    Parameters
    ----------
    lanes : int
        Number of independent command channels.
    horizon : float
        How far back (s) reads may reach; older samples are dropped when space is needed.
    """

    def __init__(self, lanes: int = 1, horizon: float = 1.0, capacity: int = 4096) -> None:
        self.lanes = lanes
        self.horizon = horizon
        self._t = np.empty(capacity)
        self._v = np.empty((capacity, lanes))
        self._n = 0

    def __len__(self) -> int:
        return self._n

    @property
    def last_time(self) -> float | None:
        return float(self._t[self._n - 1]) if self._n else None

    def push(self, t: float, value: Array | float) -> None:
        """Add the sample ``value`` (one per lane) taken at ``t``; times must not go back."""
        if self._n and t < self._t[self._n - 1]:
            raise ValueError(f"delay line: sample time {t} is before the newest ({self._t[self._n - 1]})")
        if self._n and t == self._t[self._n - 1]:
            self._v[self._n - 1] = value  # same instant: the newer value wins
            return
        if self._n == self._t.size:
            self._make_room(t)
        self._t[self._n] = t
        self._v[self._n] = value
        self._n += 1

    def _make_room(self, t: float) -> None:
        keep_from = int(np.searchsorted(self._t[: self._n], t - self.horizon, side="right")) - 1
        keep_from = max(keep_from, 0)
        if keep_from == 0:  # nothing old enough to drop: grow
            self._t = np.concatenate([self._t, np.empty_like(self._t)])
            self._v = np.concatenate([self._v, np.empty_like(self._v)])
            return
        m = self._n - keep_from
        self._t[:m] = self._t[keep_from : self._n]
        self._v[:m] = self._v[keep_from : self._n]
        self._n = m

    def read(self, q: Array) -> Array:
        """Values at times ``q`` (any shape), shape ``q.shape + (lanes,)``."""
        q = np.asarray(q, dtype=float)
        n = self._n
        if n == 0:
            return np.zeros((*q.shape, self.lanes))
        t, v = self._t[:n], self._v[:n]
        if self.lanes == 1:  # one C call: linear between samples, 0 before the first, the last held
            return np.interp(q, t, v[:, 0], left=0.0)[..., None]
        i = np.searchsorted(t, q, side="right")  # samples at or before q
        lo = np.clip(i - 1, 0, n - 1)
        hi = np.clip(i, 0, n - 1)
        span = t[hi] - t[lo]
        a = np.where(span > 0, (q - t[lo]) / np.where(span > 0, span, 1.0), 0.0)
        out = v[lo] + a[..., None] * (v[hi] - v[lo])
        return np.where((i == 0)[..., None], 0.0, out)


@dataclass(frozen=True)
class ActuatorConfig:
    """Optional actuator imperfections; the defaults are the paper's ideal actuator.

    Attributes
    ----------
    force_limit : float or None
        |f| limit (N); every sample it cuts is counted.
    lag_tau : float
        First-order lag time constant (s); 0 = none.
    cmd_timeout : float or None
        No valid command for this long (s) -> applied force 0 and the timeout flag.
    """

    force_limit: float | None = None
    lag_tau: float = 0.0
    cmd_timeout: float | None = None


class Actuator:
    """Delay line + lag + fault + limit + timeout for ``lanes`` lanes (pure: times are arguments)."""

    def __init__(self, delay: DelayProfile, fault: Fault, config: ActuatorConfig, lanes: int = 1,
                 t0: float = 0.0) -> None:
        self.delay = delay
        self.fault = fault
        self.config = config
        self.line = DelayLine(lanes, horizon=delay.max + 1.0)
        self.lanes = lanes
        self._lag = np.zeros(lanes)
        self._lag_t: float | None = None
        self.last_valid = t0  # silence is measured from the start until a command arrives
        self.received = False
        self.timed_out = False
        self.timeouts = 0
        self.limited_samples = 0

    def command(self, t: float, u: Array | float) -> None:
        """A valid command ``u`` (N, per lane) received at ``t``."""
        last = self.line.last_time
        if self.timed_out and last is not None and last < t - RESTART_EDGE:
            self.line.push(t - RESTART_EDGE, 0.0)  # after a timeout the command restarts as a step from 0
        self.line.push(t, u)
        self.last_valid = t
        self.received = True
        self.timed_out = False

    def cmd_age(self, t: float) -> float:
        """Time since the last valid command (inf if none yet)."""
        return t - self.last_valid if self.received else math.inf

    def applied(self, times: Array) -> Array:
        """Applied force at ``times`` (increasing, any shape), shape ``times.shape + (lanes,)``."""
        times = np.asarray(times, dtype=float)
        return self.applied_from(times, times - self.delay.at(times), self.fault.at(times))

    def applied_from(self, times: Array, sent: Array, gain: Array) -> Array:
        """:meth:`applied` with the command-independent parts given: ``sent`` = t - d(t), ``gain`` = m_a(t).

        The emulator computes both ahead for a chunk of frames (they need no command).
        """
        u = self.line.read(sent)
        if self.config.lag_tau > 0:
            u = self._lagged(times.ravel(), u.reshape(-1, self.lanes)).reshape(u.shape)
        f = gain[..., None] * u
        lim = self.config.force_limit
        if lim is not None:
            over = np.abs(f) > lim
            self.limited_samples += int(np.count_nonzero(over))
            f = np.clip(f, -lim, lim)
        tmo = self.config.cmd_timeout
        if tmo is not None:
            deadline = self.last_valid + tmo
            if times.flat[-1] > deadline:  # times increase: only then can any of them be past it
                dead = times > deadline
                if not self.timed_out:
                    self.timed_out = True
                    self.timeouts += 1
                    self._lag[:] = 0.0
                    last = self.line.last_time
                    if last is not None and deadline >= last:
                        self.line.push(deadline, 0.0)  # resume from zero, not from the value before the gap
                f = np.where(dead[..., None], 0.0, f)
        return f

    def _lagged(self, t: Array, u: Array) -> Array:
        """First-order lag over samples at non-decreasing times ``t`` (trapezoidal input, exact decay)."""
        out = np.empty_like(u)
        y, tp, up = self._lag, self._lag_t, u[0]
        for k in range(t.size):
            if tp is not None and t[k] > tp:
                a = math.exp(-(t[k] - tp) / self.config.lag_tau)
                y = a * y + (1.0 - a) * 0.5 * (up + u[k])
                tp = float(t[k])
            elif tp is None:
                tp = float(t[k])
            up = u[k]
            out[k] = y
        self._lag, self._lag_t = y, tp
        return out
