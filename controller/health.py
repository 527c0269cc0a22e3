"""Actuator health: an online estimate of the effectiveness m_a from the state frames alone.

The body's equation holds whatever the road does (eq. 1; the road enters only the wheel's)::

    m_s z̈_s = -k_s x1 - c_s (x3 - x4) + m_a u(t - d(t))

so with y = m_s z̈_s + k_s x1 + c_s (x3 - x4) and φ = u(t - d), y = m_a φ. The controller
has everything: x1..x4 from STATE, m_s from MASS, k_s and c_s from the gains file's
vehicle, and its own commands u. No emulator truth (PLANT_STATUS) is used: a car has none.

How the regression is kept honest:

* **Both sides filtered alike.** x3 is quantised (0.5 mm/s a step: 0.5 m/s² a step
  when differenced at 1 kHz), so z̈_s is never differenced. Every signal goes through
  the same two cascaded first-order low-passes F(s) = 1/(τ_f s + 1)² (τ_f =
  :data:`FILTER_TAU_S`, −6 dB near 3.4 Hz), and the filtered acceleration is exact for
  the cascade: if a' = (x3 − a)/τ and b' = (a − b)/τ then b' = s F x3 = F z̈_s = (a − b)/τ.
  A filter common to y and φ leaves y_f = m_a φ_f exact (m_s, k_s, c_s constant over
  the filter's memory), and it averages the quantisation out.
* **Delay and lag.** φ is the newest command sent at least :data:`ASSUMED_DELAY_SHARE` · d̄
  plus one period before the state arrived (the middle of the certified delay range,
  plus the bus), by the commands' own send times: skipped cycles or skipped states (a
  host stall) shift nothing, and every filter step uses the time since the last state. A delay
  error Δd shifts φ's phase by ω Δd: at the body mode (~1.1 Hz) and Δd = 5 ms, 2 %,
  and F keeps the higher frequencies where the shift grows out. An actuator lag acts
  alike (its phase at 1 Hz).
* **Normalised exponential forgetting** (time constant :data:`FORGET_TAU_S`): m̂_raw =
  Σ λ^k w_k y_f φ_f / Σ λ^k w_k φ_f², each sample weighed by w = 1/P, P the filtered
  force's mean square over :data:`POWER_TAU_S`. Without it a recovered actuator (a
  quieter loop, smaller forces) would weigh less than the faulty past and the estimate
  would follow a recovery more slowly than a fault. The published estimate moves
  towards m̂_raw at most :data:`RATE_MAX` per second and never leaves
  [:data:`EST_MIN`, :data:`EST_MAX`] (bounds the contract states, not a silent clamp:
  each cycle a bound acts is counted in ``bounded``).
* **Hold without excitation.** The sums update only while the command used as φ was
  ACTIVE and not saturated, every input is finite and plausible
  (:data:`ACCEL_PLAUSIBLE`, :data:`FORCE_PLAUSIBLE`), and P is at least
  :data:`EXCITE_MIN_N`². Otherwise the estimate holds and the confidence decays with
  :data:`CONF_DECAY_TAU_S`.
* **Confidence** in [0, 1]: the excitation (P over :data:`EXCITE_FULL_N`², at most 1)
  times the share of y the fit explains (R², 0 when negative).

``degraded`` follows m̂_a with hysteresis (below :data:`DEGRADED_BELOW` with confidence
≥ :data:`DEGRADED_CONF_MIN`, back above :data:`RECOVERED_ABOVE`).

Everything here is pure: times are arguments, nothing reads a clock, nothing does I/O
(like :mod:`controller.modes`). :meth:`HealthEstimator.update` is REAL-TIME (called
from ``SuspensionController.update``): plain float arithmetic, no allocation beyond
floats.
"""

from __future__ import annotations

import math
from typing import NamedTuple

#: Time constant of each of the two low-passes both sides of the regression go through (s).
FILTER_TAU_S = 0.03
#: Forgetting time constant of the least-squares sums (s).
FORGET_TAU_S = 0.5
#: Time constant of the force's mean square that normalises each sample's weight and tests the excitation (s).
POWER_TAU_S = 0.15
#: Share of the certified delay bound d̄ taken as the delay of the command that acts now (plus one period).
ASSUMED_DELAY_SHARE = 0.5
#: Published estimate bounds (the contract: it never leaves them).
EST_MIN = 0.0
EST_MAX = 1.2
#: Forgetting time constant of the fast estimate (s): the unbounded least squares the bank's supervisor reads
#: (controller.bank), quick to see a recovery, too noisy to publish.
FAST_TAU_S = 0.08
#: Fastest the published estimate moves (1/s): a full 1 -> 0.1 step takes 0.6 s at this rate.
RATE_MAX = 1.5
#: RMS filtered force (N) below which the sums hold (no excitation) ...
EXCITE_MIN_N = 20.0
#: ... and at which the excitation factor of the confidence reaches 1.
EXCITE_FULL_N = 80.0
#: Samples whose filtered body acceleration (m/s²) or command (N) exceed these are implausible: held.
ACCEL_PLAUSIBLE = 50.0
FORCE_PLAUSIBLE = 20_000.0
#: Confidence decay time constant while holding (s).
CONF_DECAY_TAU_S = 2.0
#: ``degraded`` is raised below this estimate (with confidence >= DEGRADED_CONF_MIN) and cleared above the next.
DEGRADED_BELOW = 0.5
RECOVERED_ABOVE = 0.6
DEGRADED_CONF_MIN = 0.3
#: The estimate before any excitation: a healthy actuator, not yet confirmed (confidence 0).
PRIOR = 1.0
#: A state gap longer than this (s) starts the filters again (their memory is ~0.1 s).
GAP_RESET_S = 0.05


class Health(NamedTuple):
    """What the estimator says now."""

    m_a: float  # published estimate of the actuator effectiveness, in [EST_MIN, EST_MAX]
    confidence: float  # in [0, 1]
    degraded: bool
    excited: bool  # the last sample updated the fit (False: holding)


class HealthEstimator:
    """Recursive, forgetting least squares of m_a on the filtered body equation (see the module docstring).

    Time is passed in: each state with its receive time, each command with the time it was
    sent. The filters, the forgetting, the rate bound and the command's delay all follow
    those times, so a loop that skips cycles or a plant that skips states (a host stall)
    shifts nothing: a sample's φ is the newest command sent at least ``lag_s`` before it.

    Parameters
    ----------
    ks, cs : float
        Suspension stiffness (N/m) and damping (Ns/m) of the gains file's vehicle.
    period : float
        Nominal loop period (s): the size of the command history kept.
    delay_bound : float
        Certified delay bound d̄ (s); φ is the command sent ``lag_s = ASSUMED_DELAY_SHARE * delay_bound
        + period`` before the state's receive time.
    """

    def __init__(self, ks: float, cs: float, period: float, delay_bound: float) -> None:
        if not (ks > 0 and cs >= 0 and period > 0 and delay_bound >= 0):
            raise ValueError("health estimator: ks > 0, cs >= 0, period > 0 and delay_bound >= 0 needed")
        self.ks, self.cs, self.period = ks, cs, period
        self.lag_s = ASSUMED_DELAY_SHARE * delay_bound + period
        n = max(16, math.ceil(self.lag_s / period) + 16)  # the commands of the last cycles (a ring) ...
        self._ct = [-math.inf] * n  # ... when each was sent,
        self._u = [0.0] * n  # its force,
        self._ok = [False] * n  # and whether it may serve as a regressor
        self._k = 0
        self._lag_n = min(n - 1, max(0, round(self.lag_s / period)))
        self.samples = 0  # samples that updated the fit
        self.held = 0  # samples held (not excited, not ACTIVE, saturated, implausible)
        self.rejected = 0  # of those: non-finite or implausible inputs
        self.bounded = 0  # cycles the published estimate sat on a bound of [EST_MIN, EST_MAX]
        self.gaps = 0  # state gaps longer than GAP_RESET_S: the filters started again
        self.reset()

    @property
    def lag_cycles(self) -> int:
        """``lag_s`` in nominal periods."""
        return round(self.lag_s / self.period)

    def reset(self) -> None:
        """Forget the fit, the filters and the commands (not the counters): the estimate is PRIOR, confidence 0."""
        self._f = [0.0] * 8  # filter states: (a, b) for x3, x1, x3 - x4, u
        self._init = False
        self._t = -math.inf
        self._sxx = self._sxy = self._syy = 0.0
        self._fxx = self._fxy = 0.0
        self.fast = PRIOR
        self._pw = 0.0
        self.m_a = PRIOR
        self.confidence = 0.0
        self.degraded = False
        self.excited = False
        for i in range(len(self._u)):
            self._ct[i] = -math.inf
            self._u[i] = 0.0
            self._ok[i] = False

    def command(self, t: float, u: float, usable: bool) -> None:
        """The force commanded at ``t`` (N) and whether it may serve as a regressor (REAL-TIME).

        ``usable``: the controller was ACTIVE and the command was not saturated (a saturated
        or held command is not what the actuator's effectiveness multiplied).
        """
        k = self._k = (self._k + 1) % len(self._u)
        finite = math.isfinite(u)
        self._ct[k] = t
        self._u[k] = u if finite else 0.0
        self._ok[k] = usable and finite

    def _acting(self, t: float) -> tuple[float, bool]:
        """The newest command sent at or before ``t`` (0 and unusable if the history does not reach back).

        Commands come in time order at about one a period, so the search starts ``lag_cycles`` back from the
        newest and usually ends there.
        """
        ct, n = self._ct, len(self._ct)
        i = (self._k - self._lag_n) % n
        if ct[i] <= t:  # walk forward to the newest one still at or before t
            for _ in range(n - 1):
                j = (i + 1) % n
                if j == (self._k + 1) % n or ct[j] > t:
                    break
                i = j
            return self._u[i], self._ok[i]
        for _ in range(n - 1):  # walk back
            i = (i - 1) % n
            if ct[i] <= t:
                return self._u[i], self._ok[i]
        return 0.0, False

    def update(self, t: float, x1: float, x3: float, x4: float, ms: float) -> Health:
        """One fresh state received at ``t`` (REAL-TIME): filter it, update the fit when excited, move the estimate.

        ``ms`` is the sprung mass the law uses (clamped to the premise range by the caller).
        """
        u, usable = self._acting(t - self.lag_s)
        if not (math.isfinite(x1 + x3 + x4 + ms + t) and ms > 0):  # one test: NaN and inf carry through the sum
            self.rejected += 1
            return self._hold(0.0)
        dt = t - self._t
        if not dt > 0.0:  # the same instant again (or time going back): nothing new to filter
            return self._hold(0.0)
        self._t = t
        f = self._f
        d = x3 - x4
        if dt > GAP_RESET_S:  # a long silence: start the filters again at this sample, no step through them
            if self._init:
                self.gaps += 1
            f[0] = f[1] = x3
            f[2] = f[3] = x1
            f[4] = f[5] = d
            f[6] = f[7] = u
            self._init = True
            return self._hold(dt)
        exp = math.exp
        a = 1.0 - exp(-dt / FILTER_TAU_S)  # the step of each low-pass over this sample's interval
        f[0] += a * (x3 - f[0])
        acc = (f[0] - f[1]) / FILTER_TAU_S  # d/dt of the second stage: F applied to z̈_s
        f[1] += a * (f[0] - f[1])
        f[2] += a * (x1 - f[2])
        f[3] += a * (f[2] - f[3])
        f[4] += a * (d - f[4])
        f[5] += a * (f[4] - f[5])
        f[6] += a * (u - f[6])
        f[7] += a * (f[6] - f[7])
        phi = f[7]
        if not (abs(acc) <= ACCEL_PLAUSIBLE and abs(phi) <= FORCE_PLAUSIBLE and abs(x3) < 10.0 and abs(x1) < 1.0):
            self.rejected += 1
            return self._hold(dt)
        if not usable:
            return self._hold(dt)
        y = ms * acc + self.ks * f[3] + self.cs * f[5]
        pw = self._pw = self._pw + (1.0 - exp(-dt / POWER_TAU_S)) * (phi * phi - self._pw)
        if pw < EXCITE_MIN_N * EXCITE_MIN_N:
            return self._hold(dt)
        w = 1.0 / pw  # normalised: a quieter loop (a recovered actuator) weighs as much as a busy one
        lam = exp(-dt / FORGET_TAU_S)
        sxx = self._sxx = lam * self._sxx + w * phi * phi
        sxy = self._sxy = lam * self._sxy + w * phi * y
        syy = self._syy = lam * self._syy + w * y * y
        lf = exp(-dt / FAST_TAU_S)
        fxx = self._fxx = lf * self._fxx + w * phi * phi
        self._fxy = lf * self._fxy + w * phi * y
        self.fast = self._fxy / fxx
        if syy <= 0.0:
            return self._hold(dt)
        raw = sxy / sxx
        r2 = raw * sxy / syy
        self.confidence = min(1.0, pw / (EXCITE_FULL_N * EXCITE_FULL_N)) * (r2 if r2 > 0.0 else 0.0)
        step = RATE_MAX * dt
        m = self.m_a
        m = m + step if raw > m + step else (m - step if raw < m - step else raw)
        if m > EST_MAX or m < EST_MIN:
            self.bounded += 1
            m = EST_MAX if m > EST_MAX else EST_MIN
        self.m_a = m
        self.samples += 1
        self.excited = True
        self._flag()
        return Health(m, self.confidence, self.degraded, True)

    def _hold(self, dt: float) -> Health:
        self.held += 1
        self.excited = False
        if dt > 0.0:
            self.confidence *= math.exp(-dt / CONF_DECAY_TAU_S)
        return Health(self.m_a, self.confidence, self.degraded, False)

    def _flag(self) -> None:
        if not self.degraded and self.m_a < DEGRADED_BELOW and self.confidence >= DEGRADED_CONF_MIN:
            self.degraded = True
        elif self.degraded and self.m_a > RECOVERED_ABOVE:
            self.degraded = False

    @property
    def health(self) -> Health:
        return Health(self.m_a, self.confidence, self.degraded, self.excited)
