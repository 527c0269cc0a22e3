#!/usr/bin/env python3
"""The vehicle-level law and its decentralised fallback offline, against passive, the per-corner reliable design and a
tuned per-corner skyhook.

Run: ``python bench/bench_vehicle.py [--law FILE]`` (default: the shipped
``qcar_model/data/full_vehicle_law.toml``). Prints one table of ratios to the passive car;
asserts nothing.

- Scenarios held out from every design and tuning (the shipped files full_heldout_*, seeds
  201-206): ISO C and D at 35 and 70 km/h, FL failed to 0.1 at 5 s, FL recovering 0.1 -> 1
  at 5 s, and full_bump_left.
- Every corner: 5 ms delay, 2 ms lag, 8 kN limit; 20 s per ISO run.
- The skyhook's c is tuned here on training roads (ISO C and D at 35 km/h, seeds 100-102):
  the best mean weighted ratio whose peak stroke stays within 0.9 z_max.
- Columns: ISO 2631-1 weighted RMS (Wk heave, We pitch and roll) over passive; the peak
  stroke / z_max over the four corners; the peak dynamic tyre load over passive's; the
  largest RMS force of a corner.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from plant_emulator.fullcar import FullScenario, corner_gains, full_scenario, simulate
from qcar_model.fullcar import CORNERS, load_full_vehicle
from qcar_model.vehiclegains import load_vehicle_gains

DATA = Path(__file__).resolve().parents[1] / "qcar_model" / "data"


#: The shipped held-out scenario files (plant_emulator/scenarios/full), by the table's row label.
HELD_OUT = [(label, full_scenario(name)) for label, name in (
    ("ISO C 35", "full_heldout_iso_c_35"), ("ISO D 35", "full_heldout_iso_d_35"),
    ("ISO C 70", "full_heldout_iso_c_70"), ("ISO D 70", "full_heldout_iso_d_70"),
    ("FL fails", "full_heldout_fl_fails"), ("FL recovers", "full_heldout_fl_recovers"),
    ("bump left", "full_bump_left"))]
TRAINING = [FullScenario(f"t{g}{s}", grade=g, seed=s, duration=20.0) for g in "CD" for s in (100, 101, 102)]


def figures(sc: FullScenario, K: np.ndarray | None, passive: dict[str, float]) -> dict[str, float]:
    car = load_full_vehicle()
    a = simulate(car, sc.roads(car, 5e-4), K, sc.corner_actuators()).scores()
    out = {ax: a[f"{ax}_w_rms"] / passive[f"{ax}_w_rms"] for ax in ("heave", "pitch", "roll")}
    out["stroke"] = max(a[f"{c}_stroke_peak"] for c in CORNERS)
    out["tyre"] = max(a[f"{c}_tyre_peak"] / passive[f"{c}_tyre_peak"] for c in CORNERS)
    out["force"] = max(a[f"{c}_force_rms"] for c in CORNERS)
    return out


def passive_scores(sc: FullScenario) -> dict[str, float]:
    car = load_full_vehicle()
    return simulate(car, sc.roads(car, 5e-4), None, sc.corner_actuators()).scores()


def skyhook(c: float) -> np.ndarray:
    return np.tile([0.0, 0.0, -c, 0.0], (4, 1))


def tune_skyhook() -> float:
    ps = [passive_scores(sc) for sc in TRAINING]
    best, best_c = np.inf, 0.0
    for c in (1000.0, 2000.0, 4000.0, 8000.0, 12000.0, 20000.0, 30000.0, 45000.0, 60000.0):
        fs = [figures(sc, skyhook(c), p) for sc, p in zip(TRAINING, ps, strict=True)]
        if max(f["stroke"] for f in fs) > 0.9:
            continue
        score = float(np.mean([(f["heave"] + f["pitch"] + f["roll"]) / 3 for f in fs]))
        if score < best:
            best, best_c = score, c
    return best_c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--law", default=str(DATA / "full_vehicle_law.toml"), help="a vehicle gains file")
    args = ap.parse_args()
    car = load_full_vehicle()
    t0 = time.perf_counter()
    law = load_vehicle_gains(args.law)
    c = tune_skyhook()
    laws = {"vehicle law": law.K, **({"its fallback": law.fallback.K} if law.fallback is not None else {}),
            f"skyhook c={c:g}": skyhook(c),
            "reliable per corner": corner_gains(car, [str(DATA / "full_front.toml"), str(DATA / "full_rear.toml")])}
    print(f"vehicle law {args.law}: gamma {law.gamma:.4g}, d-bar {law.dbar_s * 1e3:g} ms, m_a >= {law.fault_min:g}; "
          f"skyhook tuned on training roads: c = {c:g} N s/m")
    print(f"{'scenario':<12} {'law':<22} {'heave':>6} {'pitch':>6} {'roll':>6} {'stroke':>7} {'tyre':>6} {'F rms':>6}")
    for name, sc in HELD_OUT:
        p = passive_scores(sc)
        for lname, K in laws.items():
            f = figures(sc, K, p)
            print(f"{name:<12} {lname:<22} {f['heave']:6.3f} {f['pitch']:6.3f} {f['roll']:6.3f} {f['stroke']:7.3f} "
                  f"{f['tyre']:6.3f} {f['force']:6.0f}")
    print(f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
