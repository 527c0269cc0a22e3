"""The actuator-health estimate measured offline: the compiled closed loop, then the estimator on what the bus carries.

The estimator does not act on the control law (it only reports), so running it over a
closed-loop trace is exactly running it in the loop. :func:`evaluate` runs a scenario
with a gains file in the offline emulator (compiled kernel where installed), rebuilds
each frame's command u_k = Σ h_j K_j x(t_k) with the same law the run used, quantises
the states and masses as the STATE and MASS frames do (the DBC's scalings; MASS every
10 ms), and feeds :class:`controller.health.HealthEstimator` as ``SuspensionController``
does: one fresh state a cycle, then that cycle's command. The truth is the scenario's
m_a(t). ``ks_scale``/``cs_scale`` give the estimator a wrong vehicle, for the bias.

Figures (:class:`HealthRun`): the share of time after :data:`SETTLE_S` within
:func:`tolerance`, each step's time to 90 % of its change, false ``degraded`` time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from can_db import Kind, cycle_time_s
from controller.health import HealthEstimator
from plant_emulator.offline import Pdc, simulate
from plant_emulator.sim import Setup
from qcar_model.gainsfile import GainsFile

Array = NDArray[np.float64]

#: The accuracy is judged from this long after the start (s): the filters and the fit fill first.
SETTLE_S = 2.0
#: STATE / MASS resolution as the DBC carries them (x1, x2 m; x3, x4 m/s; ms kg).
STATE_LSB = (3.125e-5, 3.125e-5, 5e-4, 1e-3)
MASS_LSB = 0.1
#: MASS frames' period (s): the DBC's (GenMsgCycleTime), as the plant sends them
MASS_PERIOD_S = cycle_time_s(Kind.MASS)


def tolerance(m_a: Array | float) -> Array:
    """The accuracy band of the issue: max(0.05, 0.1 m_a)."""
    band: Array = np.maximum(0.05, 0.1 * np.asarray(m_a, dtype=np.float64))
    return band


@dataclass(frozen=True)
class HealthRun:
    """One offline run's estimate beside the truth."""

    t: Array  # state sample times (s)
    truth: Array  # m_a(t)
    estimate: Array  # published m̂_a
    confidence: Array
    degraded: NDArray[np.bool_]

    def within(self, after: float = SETTLE_S) -> float:
        """Share of the samples after ``after`` with |m̂ - m_a| <= tolerance(m_a)."""
        sel = self.t >= after
        return float(np.mean(np.abs(self.estimate[sel] - self.truth[sel]) <= tolerance(self.truth[sel])))

    def step_time(self, t_step: float, before: float, after: float, share: float = 0.9) -> float:
        """Seconds from ``t_step`` until m̂ covered ``share`` of the change (inf if never)."""
        target = before + share * (after - before)
        sel = self.t >= t_step
        t, e = self.t[sel], self.estimate[sel]
        reached = e <= target if after < before else e >= target
        return float(t[np.argmax(reached)] - t_step) if np.any(reached) else float("inf")

    def false_degraded_s(self, healthy_above: float = 0.6) -> float:
        """Seconds flagged ``degraded`` while the truth was above ``healthy_above``."""
        dt = float(np.median(np.diff(self.t))) if self.t.size > 1 else 0.0
        return float(np.sum(self.degraded & (self.truth > healthy_above)) * dt)


def _commands(setup: Setup, gains: GainsFile, x_prev: Array, t: Array) -> Array:
    """u_k of every frame from x(t_k), by the law the offline run used (Pdc.forces, one frame at a time)."""
    law = Pdc.from_files([gains])
    ms, mu = setup.masses.at(t)
    ms, mu = np.broadcast_to(ms, t.shape), np.broadcast_to(mu, t.shape)
    return np.array([float(law.forces(float(t[k]), x_prev[k][:, None], float(ms[k]), float(mu[k]))[0])
                     for k in range(t.size)])


def evaluate(setup: Setup, gains: GainsFile, ks_scale: float = 1.0, cs_scale: float = 1.0,
             force_limit: float | None = None, skip: NDArray[np.bool_] | None = None) -> HealthRun:
    """Run ``setup`` closed by ``gains`` offline and the estimator over what the bus would carry.

    ``skip``: frames whose state the controller never saw and whose cycle it never ran (a host stall),
    one flag per frame; their samples in the result hold the last estimate.
    """
    _, tr = simulate(setup, Pdc.from_files([gains]), trace=True)
    assert tr is not None
    a = tr.arrays()
    n = a["t"].size
    x_end = a["x"][:, :, 0]  # (N, 4): state at each frame's end
    x_prev = np.vstack([np.zeros((1, 4)), x_end[:-1]])  # the state each frame's command answered
    t: Array = np.arange(n, dtype=np.float64) * setup.period  # t_k: the frame's start, when its state was sampled
    u = _commands(setup, gains, x_prev, t)
    xq = np.round(x_prev / np.array(STATE_LSB)) * np.array(STATE_LSB)
    ms_all = np.broadcast_to(setup.masses.at(t)[0], t.shape)
    every = max(1, round(MASS_PERIOD_S / setup.period))
    ms_q = np.round(ms_all[(np.arange(n) // every) * every] / MASS_LSB) * MASS_LSB
    v = gains.vehicle
    ms_q = np.clip(ms_q, v.ms_min, v.ms_max)  # the premise range the law clamps to
    est = HealthEstimator(v.ks * ks_scale, v.cs * cs_scale, setup.period, gains.design.dbar_s)
    out = np.empty((n, 3))
    for k in range(n):
        if skip is not None and skip[k]:
            out[k] = out[k - 1] if k else (est.m_a, est.confidence, est.degraded)
            continue
        tk = float(t[k])
        h = est.update(tk, float(xq[k, 0]), float(xq[k, 2]), float(xq[k, 3]), float(ms_q[k]))
        out[k] = (h.m_a, h.confidence, h.degraded)
        uk = float(u[k])
        saturated = force_limit is not None and abs(uk) > force_limit
        est.command(tk, uk, not saturated)
    return HealthRun(t, np.asarray(setup.fault.at(t), dtype=np.float64), out[:, 0], out[:, 1], out[:, 2] > 0.5)


def with_fault(setup: Setup, fault: object) -> Setup:
    """``setup`` with another fault profile."""
    return replace(setup, fault=fault)  # type: ignore[arg-type]


def from_bus_log(path: str) -> HealthRun:
    """The estimate as CTRL_HEALTH carried it on the bus, beside PLANT_STATUS's m_a (bench truth), from a bus log.

    Times are seconds from the first PLANT_STATUS (the plant's t = 0: it sends one at its first
    tick); each CTRL_HEALTH sample is paired with the newest PLANT_STATUS before it. Raises
    ``can_db.buslog.BusLogError`` for a missing or empty log, ``ValueError`` when it holds no
    CTRL_HEALTH or no PLANT_STATUS frame.
    """
    from can_db import CtrlHealth, PlantStatus, decode
    from can_db.buslog import read_log

    msgs = read_log(path)
    t0 = math.nan
    truth = float("nan")
    rows: list[tuple[float, float, float, float, bool]] = []
    for m in msgs:
        try:
            _, _, v = decode(m.arbitration_id, bytes(m.data))
        except (KeyError, ValueError):
            continue
        if isinstance(v, PlantStatus):
            truth = v.fault_gain
            if t0 != t0:
                t0 = m.timestamp
        elif isinstance(v, CtrlHealth):
            rows.append((m.timestamp - t0, truth, v.m_a, v.confidence, v.degraded))
    a = np.array(rows, dtype=np.float64).reshape(-1, 5)
    a = a[~np.isnan(a[:, 1])]  # before the first PLANT_STATUS there is no truth to compare with
    if not a.size:
        raise ValueError(f"{path}: no CTRL_HEALTH frames with a PLANT_STATUS before them")
    return HealthRun(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4] > 0.5)
