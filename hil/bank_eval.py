"""The design bank scored offline, with the service's own controller in the loop (never the true m_a).

Each bank run closes the emulator with :class:`hil.inloop.ServiceLaw`: the
estimator, the selection, the supervisor, the modes and the saturation are the
service's, fed the STATE and MASS frames a plant sends. The baselines (the tuned
skyhook, the reliable default) run on exactly the same roads, masses, delay and faults
(the compiled loop). The figures the design-bank issue asks for:

* :func:`constant_rows`: at each constant m_a, RMS body acceleration over the passive
  car's, mean over the road's seeds; the peak stroke and tyre-load ratios (worst seed);
* :func:`step_rows`: for each fault-step scenario, the peaks over the whole run and the
  RMS body acceleration over the :data:`WINDOW_S` after each step against the default's
  over the same window, and whether the run stayed bounded.

Roads: ISO 8608 C and D in physical scaling and the paper's bump, on seeds no tuning
used (:data:`HELD_OUT_SEEDS`; the weights, the grid and each member's tuning were chosen
on seeds 100-102).

Every controller meets the service's force limit (:data:`FORCE_LIMIT`, on the command):
the bank through the service's controller, which clamps its commands; the baselines at a
constant fault as the equal applied limit m_a x FORCE_LIMIT, and in the fault steps the
default through the service's controller too. Without it a baseline would be scored with
an actuator the service never gives it (at m_a = 0.1 the default commands up to 15 kN on
ISO D).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.core import DEFAULT_FORCE_LIMIT
from hil.inloop import ServiceLaw
from plant_emulator.actuator import ActuatorConfig
from plant_emulator.compare import road_lanes
from plant_emulator.offline import Passive, Pdc, simulate
from plant_emulator.physics import Array
from plant_emulator.profiles import Fault
from plant_emulator.roads import PiecewiseRoad
from plant_emulator.sim import Setup
from qcar_model.gainsfile import GainsFile

HELD_OUT_SEEDS = (0, 1, 2)
ROADS = ("iso-C", "iso-D", "bump")
FAULTS = (1.0, 0.5, 0.3, 0.1)
DURATION_S = 20.0
#: The window after a fault step its RMS is judged over (s).
WINDOW_S = 2.0
#: The command limit every controller meets (N): the service's default.
FORCE_LIMIT = DEFAULT_FORCE_LIMIT


@dataclass(frozen=True)
class Run:
    """One lane's trace: body acceleration, stroke and tyre-load ratios, force at each frame end."""

    t: Array
    accel: Array
    stroke: Array
    tire: Array
    force: Array
    law: ServiceLaw | None = None

    def rms(self, a: float = 0.0, b: float = math.inf) -> float:
        sel = (self.t > a) & (self.t <= b)
        return float(np.sqrt(np.mean(self.accel[sel] ** 2)))


def _run(setup: Setup, controller: Any) -> Run:
    _, tr = simulate(setup, controller, trace=True)
    assert tr is not None
    a = tr.arrays()
    v = setup.vehicle
    x = a["x"]
    ms = float(np.mean([v.ms_min, v.ms_max]))
    mu = float(np.mean([v.mu_min, v.mu_max]))
    tire = v.kt * x[:, 1, :] / ((ms + mu) * v.g)
    return Run(a["t"], a["accel"][:, 0], np.abs(x[:, 0, 0]) / v.zmax, np.abs(tire[:, 0]), a["force"][:, 0],
               controller if isinstance(controller, ServiceLaw) else None)


def lane(road: PiecewiseRoad, i: int) -> PiecewiseRoad:
    return PiecewiseRoad(road.times, road.zr[:, i : i + 1])


def run_law(setup: Setup, law: str, g: GainsFile) -> Run:
    """``law``: "service" (the bank through the service's controller), "pdc" or "passive"."""
    if law == "service":
        return _run(setup, ServiceLaw(g, rate=1.0 / setup.period))
    if law == "pdc":
        return _run(setup, Pdc.from_files([g]))
    return _run(setup, Passive(1))


def constant_rows(files: dict[str, tuple[str, GainsFile]], vehicle: Any, faults: tuple[float, ...] = FAULTS,
                  roads: tuple[str, ...] = ROADS, seeds: tuple[int, ...] = HELD_OUT_SEEDS,
                  duration: float = DURATION_S, progress: Callable[[str], None] = lambda m: None
                  ) -> list[dict[str, Any]]:
    """One row per (controller, m_a, road): ``ratio`` (RMS accel / passive's, mean over seeds), ``stroke`` and
    ``tire`` (peaks, worst seed). ``files``: name -> (law, gains file)."""
    road, tags = road_lanes(roads, list(seeds), duration)
    rows = []
    for f in faults:
        progress(f"m_a = {f:g}: {len(files)} controllers x {len(tags)} lanes")
        passive: dict[int, float] = {}
        runs: dict[tuple[str, int], Run] = {}
        for i in range(len(tags)):
            setup = Setup(vehicle, road=lane(road, i), fault=Fault.constant(f), duration=duration,
                          actuator=ActuatorConfig(force_limit=f * FORCE_LIMIT))  # = the command limit at a constant f
            passive[i] = run_law(setup, "passive", next(iter(files.values()))[1]).rms()
            for name, (law, g) in files.items():
                runs[(name, i)] = run_law(setup, law, g)
        for name in files:
            for rname in roads:
                idx = [i for i, (r, _) in enumerate(tags) if r == rname]
                rr = [runs[(name, i)] for i in idx]
                rows.append({"controller": name, "m_a": f, "road": rname,
                             "ratio": float(np.mean([r.rms() / passive[i] for r, i in zip(rr, idx, strict=True)])),
                             "stroke": float(max(np.max(r.stroke) for r in rr)),
                             "tire": float(max(np.max(r.tire) for r in rr)),
                             "switches": int(sum(len(r.law.changes) for r in rr if r.law is not None)),
                             "trips": int(sum(r.law.ctrl.supervisor_trips for r in rr if r.law is not None))})
    return rows


def step_times(fault: Fault) -> list[float]:
    """The times m_a changes (what the windows start at)."""
    return [float(t) for t, g0, g1 in zip(fault.times[1:], fault.gains, fault.gains[1:], strict=False) if g1 != g0]


def step_rows(scenarios: list[tuple[str, Setup]], bank: GainsFile, default: GainsFile,
              progress: Callable[[str], None] = lambda m: None) -> list[dict[str, Any]]:
    """Per scenario: peaks and bounded (bank), and the worst window's RMS ratio bank / default."""
    rows = []
    for name, setup in scenarios:
        progress(f"{name}")
        b = run_law(setup, "service", bank)
        d = run_law(setup, "service", default)  # the service's clamp on the command, as the bank's
        p = run_law(setup, "passive", default)
        times = [t for t in step_times(setup.fault) if t + WINDOW_S <= setup.duration]
        ratios = [b.rms(t, t + WINDOW_S) / d.rms(t, t + WINDOW_S) for t in times]
        worst = int(np.argmax(ratios)) if ratios else -1
        bounded = bool(np.all(np.isfinite(b.accel)) and np.max(b.stroke) < 10)
        rows.append({"scenario": name, "bounded": bounded, "stroke": float(np.max(b.stroke)),
                     "tire": float(np.max(b.tire)), "window_ratio": float(max(ratios)) if ratios else math.nan,
                     "worst_step_t": times[worst] if ratios else math.nan, "steps": len(times),
                     "ratio": b.rms() / p.rms(), "default_ratio": d.rms() / p.rms(),
                     "switches": len(b.law.changes) if b.law else 0,
                     "trips": b.law.ctrl.supervisor_trips if b.law else 0})
    return rows


def scenario_setup(path: str) -> Setup:
    """A scenario file's setup (a shipped scenario's stem works too)."""
    from plant_emulator.scenario import load_scenario

    return load_scenario(path).setup
