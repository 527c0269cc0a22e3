"""Several controllers on the same roads, seeds and faults, offline: one table.

Every controller (the passive car and one PDC law per gains file) runs on exactly
the same road realisations, masses, delay and fault levels: per fault level, one
batched simulation of all (controller, road, seed) lanes (:func:`~plant_emulator.offline.simulate`,
the compiled kernel where available). A cell is the mean over seeds of each lane's
figures, except the peaks and the constraint flags, which take the worst seed.

Roads (:data:`ROADS`): ISO 8608 classes B, C, D in physical scaling at the paper's
35 km/h (random, one realisation per seed), and the paper's bump, eq. (39) (one
realisation; its seeds are identical). The default fault levels are m_a = 0.1, 0.3,
0.5 (the paper's range) and 1.0 (a healthy actuator).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.offline import Controller, Mixed, Passive, Pdc, simulate
from plant_emulator.physics import Array
from plant_emulator.profiles import Fault
from plant_emulator.roads import ISO_GRADES, LOW_CUT_N, PAPER_SPEED, BumpRoad, PiecewiseRoad, iso_road
from plant_emulator.sim import KERNELS, Setup
from plant_emulator.table import row_seed
from qcar_model.gainsfile import GainsFile
from qcar_model.vehicle import Vehicle

ROADS = ("iso-B", "iso-C", "iso-D", "bump")
DEFAULT_ROADS = ("iso-C", "iso-D", "bump")
DEFAULT_FAULTS = (0.1, 0.3, 0.5, 1.0)
DEFAULT_SEEDS = 3
DEFAULT_DURATION = 20.0
#: Figures of a cell: means over seeds of the RMS values, worst seed of the peaks.
MEAN_KEYS = ("rms_accel", "rms_stroke", "rms_tire", "rms_force")
PEAK_KEYS = ("peak_accel", "peak_stroke_ratio", "peak_tire_ratio", "peak_force")


class CompareError(ValueError):
    """Bad comparison input (one line naming it)."""


def road_lanes(names: tuple[str, ...], seeds: list[int], duration: float, dt: float = 1e-3,
               low_cut: float = LOW_CUT_N, raw_seeds: bool = False) -> tuple[PiecewiseRoad, list[tuple[str, int]]]:
    """All (road, seed) lanes as one sampled road, and the (road, seed) of each lane.

    Each ISO grade draws its own roads (seed :func:`~plant_emulator.table.row_seed` of the grade's
    index and the sample); ``raw_seeds`` uses the seeds as given, for figures made that way.
    """
    n = math.ceil(duration / dt - 1e-9)
    times: Array = dt * np.arange(n + 1, dtype=float)
    cols: list[np.ndarray] = []
    tags: list[tuple[str, int]] = []
    for name in names:
        if name.startswith("iso-") and name[4:] in ISO_GRADES:
            grade = list(ISO_GRADES).index(name[4:])  # each grade its own roads (not scaled copies of one)
            lane_seeds = seeds if raw_seeds else [row_seed(grade, s) for s in seeds]
            r = iso_road(ISO_GRADES[name[4:]], PAPER_SPEED, duration, lane_seeds, dt=dt, convention="physical",
                         low_cut=low_cut)
            cols += [r.zr[:, i] for i in range(r.lanes)]
        elif name == "bump":
            z = BumpRoad(start=1.0).displacement(times)[:, 0]
            cols += [z] * len(seeds)
        else:
            raise CompareError(f"road {name!r}: must be one of {', '.join(ROADS)}")
        tags += [(name, s) for s in seeds]
    return PiecewiseRoad(times, np.column_stack(cols)), tags


@dataclass(frozen=True)
class Comparison:
    """``cells[(controller, fault, road)]`` = figures; controllers in order, "passive" first."""

    controllers: list[str]
    faults: tuple[float, ...]
    roads: tuple[str, ...]
    seeds: list[int]
    duration: float
    cells: dict[tuple[str, float, str], dict[str, Any]]
    kernel: str

    def as_json(self) -> dict[str, Any]:
        return {"controllers": self.controllers, "faults": list(self.faults), "roads": list(self.roads),
                "seeds": self.seeds, "duration_s": self.duration, "kernel": self.kernel,
                "cells": [{"controller": c, "m_a": f, "road": r, **v} for (c, f, r), v in self.cells.items()]}


def fault_cells(files: list[tuple[str, GainsFile]], vehicle: Vehicle, f: float, roads: tuple[str, ...],
                seeds: list[int], duration: float, kernel: str, force_limit: float | None, low_cut: float,
                raw_seeds: bool, law: Callable[[GainsFile, int], Controller] | None) -> dict[str, dict[str, Any]]:
    """The cells of one fault level, ``"controller|road"`` -> figures (a campaign task: its own roads and
    controllers, so a worker needs nothing else)."""
    from plant_emulator.actuator import ActuatorConfig

    road, tags = road_lanes(roads, seeds, duration, low_cut=low_cut, raw_seeds=raw_seeds)
    nl = len(tags)
    names = ["passive"] + [n for n, _ in files]
    parts: list[Controller] = [Passive(nl)] + [law(g, nl) if g.bank and law is not None else
                                               Pdc.from_files([g] * nl) for _, g in files]
    road_all = PiecewiseRoad(road.times, np.tile(road.zr, (1, len(parts))))
    setup = Setup(vehicle, road=road_all, fault=Fault.constant(f), duration=duration, kernel=kernel,
                  actuator=ActuatorConfig(force_limit=force_limit))
    metrics, _ = simulate(setup, Mixed(parts))
    cells: dict[str, dict[str, Any]] = {}
    for ci, cname in enumerate(names):
        for rname in roads:
            lanes = [ci * nl + i for i, (r, _) in enumerate(tags) if r == rname]
            figs = [metrics.lane(i) for i in lanes]
            cell: dict[str, Any] = {k: float(np.mean([x[k] for x in figs])) for k in MEAN_KEYS}
            cell.update({k: float(np.max([x[k] for x in figs])) for k in PEAK_KEYS})
            cell["stroke_ok"] = cell["peak_stroke_ratio"] < 1.0
            cell["tire_ok"] = cell["peak_tire_ratio"] < 1.0
            cells[f"{cname}|{rname}"] = cell
    for cname in names:  # ratios to the passive car on the same lanes
        for rname in roads:
            c, p = cells[f"{cname}|{rname}"], cells[f"passive|{rname}"]
            c["accel_ratio"] = c["rms_accel"] / p["rms_accel"] if p["rms_accel"] > 0 else math.nan
    return cells


def compare(files: list[tuple[str, GainsFile]], vehicle: Vehicle, faults: tuple[float, ...] = DEFAULT_FAULTS,
            roads: tuple[str, ...] = DEFAULT_ROADS, seeds: list[int] | None = None,
            duration: float = DEFAULT_DURATION, kernel: str = KERNELS[0], force_limit: float | None = None,
            progress: Callable[[str], None] | None = None, low_cut: float = LOW_CUT_N,
            raw_seeds: bool = False, law: Callable[[GainsFile, int], Controller] | None = None,
            workers: int = 1, scheduler: str | None = None, store: Path | None = None) -> Comparison:
    """Score ``files`` (name, gains) and the passive car; see the module docstring (``low_cut``,
    ``raw_seeds``: :func:`road_lanes`). ``law(gains, lanes)`` builds the controller of a file that is no PDC
    law (a design bank: ``qcar-bench`` passes the service's own controller, one per lane; picklable for a
    campaign). Each fault level is one task of a campaign (:mod:`qcar_rt.campaign`): ``workers=1`` here in
    order, else on Dask; the cells are the same either way. ``store``: each fault level's cells saved there
    as they arrive, and taken from there by a run with the same inputs (resumption).
    """
    from qcar_rt.campaign import Task, run

    seeds = list(range(DEFAULT_SEEDS)) if seeds is None else seeds
    for name, g in files:
        if g.vehicle.as_dict() != vehicle.as_dict():
            raise CompareError(f"{name}: designed for vehicle '{g.vehicle.name}', the comparison uses "
                               f"'{vehicle.name}'")
    for f in faults:
        if not 0.0 <= f <= 1.0:
            raise CompareError(f"fault m_a = {f!r}: must be in [0, 1]")
    for name, g in files:
        if g.bank and law is None:
            raise CompareError(f"{name}: a design bank needs the controller's estimate in the loop: "
                               "compare it with qcar-bench --compare")
    names = ["passive"] + [n for n, _ in files]
    nl = len(seeds) * len(roads)
    if progress:
        progress(f"{len(faults)} fault levels x {len(names)} controllers x {nl} lanes, {duration:g} s each")
    ident = {"files": [[n, g.content_hash] for n, g in files], "vehicle": vehicle.as_dict(), "roads": list(roads),
             "seeds": list(seeds), "duration": duration, "kernel": kernel, "force_limit": force_limit,
             "low_cut": low_cut, "raw_seeds": raw_seeds}
    tasks = [Task({"kind": "compare", "m_a": f, **ident}, fault_cells,
                  (files, vehicle, f, roads, seeds, duration, kernel, force_limit, low_cut, raw_seeds, law),
                  f"m_a = {f:g}") for f in faults]
    out = run(tasks, workers=workers, scheduler=scheduler, store=store, what="compare", progress=progress is not None,
              log=progress or (lambda m: None))
    cells: dict[tuple[str, float, str], dict[str, Any]] = {}
    for f, fc in zip(faults, out, strict=True):
        for cname in names:
            for rname in roads:
                cells[(cname, f, rname)] = fc[f"{cname}|{rname}"]
    return Comparison(names, tuple(faults), tuple(roads), seeds, duration, cells, kernel)


def format_comparison(cmp: Comparison) -> str:
    """One table: a row per (controller, road), the fault levels side by side."""
    w = 37  # one fault level's columns
    head = f"{'controller':<26}{'road':<7}" + "".join(f"{'m_a = ' + format(f, 'g'):>{w}}" for f in cmp.faults)
    sub = f"{'':<33}" + "".join(f"{'acc/pas  pk acc  z/zmax  tyre  F rms':>{w}}" for _ in cmp.faults)
    lines = [head, sub]
    for c in cmp.controllers:
        for r in cmp.roads:
            row = f"{c[-25:]:<26}{r:<7}"
            for f in cmp.faults:
                x = cmp.cells[(c, f, r)]
                flag = "" if x["stroke_ok"] and x["tire_ok"] else "!"
                row += (f"{x['accel_ratio']:>10.3f}{x['peak_accel']:>8.2f}{x['peak_stroke_ratio']:>8.2f}"
                        f"{x['peak_tire_ratio']:>6.2f}{x['rms_force']:>7.0f}{flag:1}"[-w:].rjust(w))
            lines.append(row)
    lines.append(f"acc/pas: RMS body acceleration over the passive car's on the same lanes; pk acc: peak (m/s^2); "
                 f"z/zmax, tyre: peak stroke and tyre-load ratios (< 1 holds the constraints, '!' marks a "
                 f"breach); F rms: force (N). Mean over seeds {cmp.seeds} (peaks: the worst), {cmp.duration:g} s, "
                 f"kernel {cmp.kernel}.")
    return "\n".join(lines)
