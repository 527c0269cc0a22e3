"""Full-vehicle controllers compared offline on the held-out scenarios, against passive and a tuned skyhook.

The rows of ``qcar-bench --vehicle full --compare`` and of ``bench/bench_vehicle.py``. Each
controller runs on the shipped held-out scenario files (``full_heldout_*`` and
``full_bump_left``), with every corner's actuator as the file gives it (5 ms delay, 2 ms lag,
8 kN limit), and is scored as ratios to the passive car on the same road:

* heave, pitch and roll: ISO 2631-1 weighted RMS (Wk heave, We pitch and roll) over passive's;
* stroke: the peak suspension stroke over the four corners, as a share of z_max;
* tyre: the peak dynamic tyre load over the four corners, over passive's at the same corner;
* force: the largest RMS actuator force of a corner (N).

The baselines play by one rule: a per-corner skyhook ``f = -c zs'`` whose ``c`` is tuned on
training roads (ISO C and D at 35 km/h, seeds 100-102, none of them held out) for the best mean
weighted ratio whose peak stroke stays within :data:`STROKE_BUDGET` of z_max.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant_emulator.fullcar import FullScenario, corner_gains, simulate
from plant_emulator.fullscenario import full_scenario
from qcar_model.fullcar import CORNERS, FullVehicle

Array = NDArray[np.float64]

#: The shipped held-out scenarios, by the table's row label (plant_emulator/scenarios/full).
HELD_OUT: tuple[tuple[str, str], ...] = (
    ("ISO C 35", "full_heldout_iso_c_35"), ("ISO D 35", "full_heldout_iso_d_35"),
    ("ISO C 70", "full_heldout_iso_c_70"), ("ISO D 70", "full_heldout_iso_d_70"),
    ("FL fails", "full_heldout_fl_fails"), ("FL recovers", "full_heldout_fl_recovers"),
    ("bump left", "full_bump_left"))
#: Training roads for the baselines' tuning: never scored.
TRAINING = tuple(FullScenario(f"t{g}{s}", grade=g, seed=s, duration=20.0) for g in "CD" for s in (100, 101, 102))
#: Peak stroke (share of z_max) a tuned baseline may reach on the training roads.
STROKE_BUDGET = 0.9
SKYHOOK_GRID = (1000.0, 2000.0, 4000.0, 8000.0, 12000.0, 20000.0, 30000.0, 45000.0, 60000.0)
#: The road's sub-step (s) of the offline runs: two per 1 ms period.
SUBSTEP_S = 5e-4
FIGURES = ("heave", "pitch", "roll", "stroke", "tyre", "force")


@dataclass(frozen=True)
class Row:
    """One controller on one scenario: its figures (see the module docstring)."""

    scenario: str
    controller: str
    figures: dict[str, float]


def passive_scores(car: FullVehicle, sc: FullScenario) -> dict[str, float]:
    return simulate(car, sc.roads(car, SUBSTEP_S), None, sc.corner_actuators()).scores()


def figures(car: FullVehicle, sc: FullScenario, K: Array | None, passive: dict[str, float]) -> dict[str, float]:
    """A controller's figures on ``sc`` (``K``: 4 x 4 per corner or 4 x 16 a vehicle law; None: passive)."""
    a = simulate(car, sc.roads(car, SUBSTEP_S), K, sc.corner_actuators()).scores()
    out = {ax: a[f"{ax}_w_rms"] / passive[f"{ax}_w_rms"] for ax in ("heave", "pitch", "roll")}
    out["stroke"] = max(a[f"{c}_stroke_peak"] for c in CORNERS)
    out["tyre"] = max(a[f"{c}_tyre_peak"] / passive[f"{c}_tyre_peak"] for c in CORNERS)
    out["force"] = max(a[f"{c}_force_rms"] for c in CORNERS)
    return out


def skyhook(c: float) -> Array:
    """Every corner's skyhook ``f = -c zs'`` on its own STATE (x3 = zs')."""
    return np.tile([0.0, 0.0, -c, 0.0], (4, 1))


def tune_skyhook(car: FullVehicle) -> float:
    """The skyhook's ``c`` (N s/m) on the training roads within the stroke budget (see the module docstring)."""
    ps = [passive_scores(car, sc) for sc in TRAINING]
    best, best_c = np.inf, 0.0
    for c in SKYHOOK_GRID:
        fs = [figures(car, sc, skyhook(c), p) for sc, p in zip(TRAINING, ps, strict=True)]
        if max(f["stroke"] for f in fs) > STROKE_BUDGET:
            continue
        score = float(np.mean([(f["heave"] + f["pitch"] + f["roll"]) / 3 for f in fs]))
        if score < best:
            best, best_c = score, c
    return best_c


def is_vehicle_law(path: str) -> bool:
    """Whether ``path`` is a vehicle gains file (``kind = "vehicle"``); an unreadable file is ``GainsFileError``."""
    from pathlib import Path

    from qcar_model.gainsfile import GainsFileError
    from qcar_rt.files import FileProblemError, read_toml

    try:
        return bool(read_toml(Path(path), "gains").get("kind") == "vehicle")
    except FileProblemError as exc:
        raise GainsFileError(str(exc)) from None


def controller_gains(car: FullVehicle, entry: str) -> dict[str, Array]:
    """The controllers one ``--compare`` entry names, by row label.

    A vehicle gains file (``kind = "vehicle"``) gives its law and, if it has one, its fallback;
    ``FRONT.toml,REAR.toml`` (or one file for all four corners) gives the corner designs.
    Raises the readers' one-line errors (``GainsFileError``, ``FullCarError``).
    """
    from pathlib import Path

    from qcar_model.gainsfile import GainsFileError
    from qcar_model.vehiclegains import load_vehicle_gains

    paths = entry.split(",")
    if len(paths) == 1:
        if is_vehicle_law(paths[0]):
            law = load_vehicle_gains(paths[0])
            name = Path(paths[0]).stem
            return {name: law.K, **({f"{name} fallback": law.fallback.K} if law.fallback is not None else {})}
        paths = paths * 2
    if len(paths) != 2:
        raise GainsFileError(f"--compare: {entry}: a vehicle gains file, or FRONT.toml,REAR.toml, or one corner file")
    return {" + ".join(Path(p).stem for p in dict.fromkeys(paths)): corner_gains(car, paths)}


def compare(car: FullVehicle, laws: dict[str, Array], scenarios: tuple[tuple[str, str], ...] = HELD_OUT,
            duration: float | None = None) -> list[Row]:
    """Every controller of ``laws`` (row label: gain) on every scenario (label, shipped name or file)."""
    rows = []
    for label, name in scenarios:
        sc = full_scenario(name, duration)
        p = passive_scores(car, sc)
        rows += [Row(label, lname, figures(car, sc, K, p)) for lname, K in laws.items()]
    return rows


def format_rows(rows: list[Row]) -> str:
    width = max([len(r.controller) for r in rows] + [10])
    lines = [f"{'scenario':<12} {'controller':<{width}} {'heave':>6} {'pitch':>6} {'roll':>6} {'stroke':>7} "
             f"{'tyre':>6} {'F rms':>6}"]
    for r in rows:
        f = r.figures
        lines.append(f"{r.scenario:<12} {r.controller:<{width}} {f['heave']:6.3f} {f['pitch']:6.3f} {f['roll']:6.3f} "
                     f"{f['stroke']:7.3f} {f['tyre']:6.3f} {f['force']:6.0f}")
    return "\n".join(lines)


def rows_json(rows: list[Row]) -> list[dict[str, Any]]:
    return [{"scenario": r.scenario, "controller": r.controller, **r.figures} for r in rows]
