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

from plant_emulator.fullcompare import compare, controller_gains, format_rows, skyhook, tune_skyhook
from qcar_model.fullcar import load_full_vehicle
from qcar_model.vehiclegains import load_vehicle_gains

DATA = Path(__file__).resolve().parents[1] / "qcar_model" / "data"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--law", default=str(DATA / "full_vehicle_law.toml"), help="a vehicle gains file")
    args = ap.parse_args()
    car = load_full_vehicle()
    t0 = time.perf_counter()
    law = load_vehicle_gains(args.law)
    c = tune_skyhook(car)
    laws = {**controller_gains(car, args.law), f"skyhook c={c:g}": skyhook(c),
            "reliable per corner": controller_gains(car, f"{DATA / 'full_front.toml'},{DATA / 'full_rear.toml'}")
            .popitem()[1]}
    print(f"vehicle law {args.law}: gamma {law.gamma:.4g}, d-bar {law.dbar_s * 1e3:g} ms, m_a >= {law.fault_min:g}; "
          f"skyhook tuned on training roads: c = {c:g} N s/m")
    print(format_rows(compare(car, laws)))
    print(f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
