"""Tables II-IV of the paper: RMS body acceleration, suspension stroke, relative dynamic tyre load.

Random roads Gq(n0) in {16, 64, 256, 1024} x 1e-6 m^3 at 35 km/h, T = 100 s, the
paper's masses and delay, for the passive car, the paper's K_s (eq. 37) and K_a
(eq. 40) and any further gains files. Each cell is the mean over ``seeds``
realisations (the paper shows a single one), printed with their spread. Every row
(roughness) draws its own roads: sample s of row r (0-based, in :data:`GQS` order)
has seed :func:`row_seed` = 1000 r + s, so no two rows share a realisation (with one
seed list for all rows, white noise scaled by sqrt(Gq) made the rows exact multiples
of each other: 5 road samples, not 20). All lanes of all controllers run in one
batched simulation; every controller sees the same road realisations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant_emulator.offline import Controller, Mixed, Passive, Pdc, simulate
from plant_emulator.profiles import Fault
from plant_emulator.roads import PAPER_SPEED, iso_road
from plant_emulator.sim import AUTO_SUBSTEPS, KERNELS, Setup, resolve_kernel
from qcar_model.gainsfile import GainsFile, load_gains
from qcar_model.vehicle import paper_vehicle

GQS = (16e-6, 64e-6, 256e-6, 1024e-6)
METRICS = ("rms_accel", "rms_stroke", "rms_tire")
#: The paper's Tables II, III, IV: (passive, fuzzy K_s, reliable K_a) per Gq(n0).
PAPER: dict[str, dict[float, tuple[float, float, float]]] = {
    "rms_accel": {16e-6: (0.0081, 0.0046, 0.0041), 64e-6: (0.0152, 0.0092, 0.0083),
                  256e-6: (0.0284, 0.0183, 0.0166), 1024e-6: (0.0644, 0.0387, 0.0351)},
    "rms_stroke": {16e-6: (1.7635e-4, 9.7651e-5, 9.5584e-5), 64e-6: (3.3536e-4, 1.9626e-4, 1.9057e-4),
                   256e-6: (6.2909e-4, 3.9088e-4, 3.8283e-4), 1024e-6: (0.0014, 8.2616e-4, 8.0992e-4)},
    "rms_tire": {16e-6: (8.3596e-4, 5.2554e-4, 4.9612e-4), 64e-6: (0.0016, 0.0010, 9.9561e-4),
                 256e-6: (0.0030, 0.0021, 0.0020), 1024e-6: (0.0067, 0.0044, 0.0042)},
}
PAPER_COLUMNS = {"passive": 0, "paper_Ks": 1, "paper_Ka": 2}
DEFAULT_SEEDS = 10
#: Seeds of one row are ROW_SEED_STRIDE * row + sample: at most this many samples per row.
ROW_SEED_STRIDE = 1000


def row_seed(row: int, sample: int) -> int:
    """The road seed of sample ``sample`` in row ``row`` (roughness index in GQS order)."""
    if not 0 <= sample < ROW_SEED_STRIDE:
        raise ValueError(f"seeds: at most {ROW_SEED_STRIDE} per row, got sample {sample}")
    return ROW_SEED_STRIDE * row + sample
DEFAULT_DURATION = 100.0
#: The fault level whose active/passive ratios match the paper's tables best (see docs/user-guide.md).
DEFAULT_FAULT = 0.1


@dataclass(frozen=True)
class TableRun:
    rows: list[dict[str, Any]]
    seeds: list[int]
    duration: float
    fault: float
    convention: str
    wall_s: float
    kernel: str


def _paper_gains() -> list[tuple[str, GainsFile]]:
    from importlib import resources

    data = resources.files("qcar_model") / "data"
    return [(name, load_gains(str(data / f"{name}.toml"))) for name in ("paper_Ks", "paper_Ka")]


def row_lanes(named: list[tuple[str, GainsFile]], row: int, seeds: int, duration: float, fault: float,
              convention: str, substeps: int, kernel: str) -> list[list[dict[str, Any]]]:
    """One table row (one Gq): every controller's lane metrics over the seeds (a campaign task)."""
    v = paper_vehicle()
    gq = GQS[row]
    lane_seed = [row_seed(row, s) for s in range(seeds)]  # independent roads per row
    road = iso_road([gq] * seeds, PAPER_SPEED, duration, lane_seed, convention=convention)
    parts: list[Controller] = [Passive(seeds)] + [Pdc.from_files([g] * seeds) for _, g in named]
    road_all = type(road)(road.times, np.tile(road.zr, (1, len(parts))))
    setup = Setup(v, road=road_all, fault=Fault.constant(fault), duration=duration, substeps=substeps,
                  kernel=kernel)
    metrics, _ = simulate(setup, Mixed(parts))
    return [[metrics.lane(ci * seeds + s) for s in range(seeds)] for ci in range(len(parts))]


def run_table(extra: list[GainsFile] | None = None, seeds: int = DEFAULT_SEEDS, duration: float = DEFAULT_DURATION,
              fault: float = DEFAULT_FAULT, convention: str = "paper", substeps: int = AUTO_SUBSTEPS,
              progress: Callable[[str], None] | None = None, kernel: str = KERNELS[0], workers: int = 1,
              scheduler: str | None = None) -> TableRun:
    """Simulate every (controller, Gq, seed) lane and average over seeds (``kernel``: see :mod:`plant_emulator.sim`).

    Each Gq row is a task of a campaign (:mod:`qcar_rt.campaign`): ``workers=1`` here in order, else on Dask.
    """
    import time

    from qcar_rt.campaign import Task, run

    v = paper_vehicle()
    named: list[tuple[str, GainsFile]] = _paper_gains() + [(g.path, g) for g in (extra or [])]
    for name, g in named:
        if g.vehicle.as_dict() != v.as_dict():
            raise ValueError(f"{name}: designed for vehicle '{g.vehicle.name}', the tables use the paper's vehicle")
        if g.bank:
            raise ValueError(f"{name}: a design bank runs only against qcar-ctrl (qcar-bench --compare)")
    seed_list = list(range(seeds))
    ctrl_names = ["passive"] + [name for name, _ in named]
    if progress:
        progress(f"simulating {len(ctrl_names) * len(GQS) * seeds} lanes ({len(ctrl_names)} controllers x "
                 f"{len(GQS)} roads x {seeds} seeds) for {duration:g} s ...")
    t = time.monotonic()
    tasks = [Task({"kind": "table", "row": r}, row_lanes, (named, r, seeds, duration, fault, convention, substeps,
                                                          kernel), f"Gq {gq:g}") for r, gq in enumerate(GQS)]
    by_row = run(tasks, workers=workers, scheduler=scheduler, what="qcar-plant table",
                 progress=progress is not None and (workers > 1 or scheduler is not None),
                 log=progress or (lambda m: None))
    wall = time.monotonic() - t
    rows = []
    for ci, cname in enumerate(ctrl_names):
        for gi, gq in enumerate(GQS):
            vals = by_row[gi][ci]
            row: dict[str, Any] = {"gq": gq, "controller": cname, "fault": None if cname == "passive" else fault}
            for m in METRICS:
                row[m] = float(np.mean([x[m] for x in vals]))
                row[m + "_seed_spread"] = float(np.std([x[m] for x in vals]) / row[m]) if row[m] else 0.0
            row["stroke_ok"] = all(x["stroke_ok"] for x in vals)
            row["tire_ok"] = all(x["tire_ok"] for x in vals)
            col = PAPER_COLUMNS.get(cname)
            row["paper"] = {m: PAPER[m][gq][col] for m in METRICS} if col is not None else None
            rows.append(row)
    return TableRun(rows, seed_list, duration, fault, convention, wall, resolve_kernel(kernel))


def _cell(x: float) -> str:
    return f"{x:.4g}"


def format_table(run: TableRun) -> str:
    """Text tables: ours beside the paper's, then active/passive ratios."""
    ctrls = list(dict.fromkeys(r["controller"] for r in run.rows))
    by = {(r["controller"], r["gq"]): r for r in run.rows}
    out = [f"Tables II-IV: mean of {len(run.seeds)} road samples per row (row r, sample s: seed "
           f"{ROW_SEED_STRIDE} r + s), T = {run.duration:g} s, m_a = {run.fault:g}, road convention "
           f"'{run.convention}' (ours / paper; ± the seed spread, the std over samples / mean)"]
    titles = {"rms_accel": "II  RMS body acceleration (m/s^2)", "rms_stroke": "III RMS suspension stroke (m)",
              "rms_tire": "IV  RMS relative dynamic tyre load (-)"}
    for m in METRICS:
        out.append("")
        out.append(f"Table {titles[m]}")
        out.append("Gq(n0)     " + "".join(f"{c:>26}" for c in ctrls))
        for gq in GQS:
            cells = []
            for c in ctrls:
                r = by[(c, gq)]
                paper = r["paper"][m] if r["paper"] else None
                spread = f" ±{100 * r[m + '_seed_spread']:.0f}%"
                cells.append(f"{_cell(r[m]) + spread + ' / ' + (_cell(paper) if paper else '-'):>26}")
            out.append(f"{gq:<11.3g}" + "".join(cells))
        out.append("active/passive" + "".join(f"{c:>24}" for c in ctrls[1:]))
        for gq in GQS:
            base = by[("passive", gq)]
            cells = []
            for c in ctrls[1:]:
                r = by[(c, gq)]
                ours = r[m] / base[m]
                paper = r["paper"][m] / base["paper"][m] if r["paper"] and base["paper"] else None
                cells.append(f"{f'{ours:.3f}' + ' / ' + (f'{paper:.3f}' if paper else '-'):>24}")
            out.append(f"{gq:<14.3g}" + "".join(cells))
    out.append("")
    out.append(f"wall time {run.wall_s:.1f} s ({run.kernel} kernel)")
    return "\n".join(out)
