#!/usr/bin/env python3
"""Emulator speed: simulated seconds per wall second offline, per frame cost, and the table's wall time.

Run: ``python bench/bench_plant.py [--no-table]``. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import time

from plant_emulator.offline import Passive, Pdc, simulate
from plant_emulator.profiles import Fault
from plant_emulator.roads import PAPER_SPEED, iso_road
from plant_emulator.sim import Setup
from plant_emulator.table import run_table
from qcar_model.gainsfile import load_gains
from qcar_model.vehicle import paper_vehicle


def offline_speed(lanes: int, duration: float, substeps: int) -> float:
    v = paper_vehicle()
    ka = load_gains("qcar_model/data/paper_Ka.toml")
    road = iso_road([256e-6] * lanes, PAPER_SPEED, duration, list(range(lanes)))
    setup = Setup(v, road=road, fault=Fault.constant(0.3), duration=duration, substeps=substeps)
    ctrl = Pdc.from_files([ka] * lanes) if lanes > 1 else Pdc.from_files([ka])
    t = time.perf_counter()
    simulate(setup, ctrl)
    return duration / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--no-table", action="store_true")
    args = ap.parse_args()
    print("offline closed loop (paper K_a, ISO road, paper masses and delay), 10 s simulated")
    for lanes in (1, 60):
        for sub in (10, 20):
            r = offline_speed(lanes, 10.0, sub)
            print(f"  lanes {lanes:>3}  {sub * 1000:>6} Hz internal: {r:6.2f} sim s / wall s "
                  f"({r * lanes:7.1f} lane-s / s), {1e6 / (r * 1000):6.1f} us per 1 ms frame")
    t = time.perf_counter()
    simulate(Setup(paper_vehicle(), duration=10.0), Passive(1))
    print(f"  passive, sine road, 1 lane: {10.0 / (time.perf_counter() - t):.2f} sim s / wall s")
    if not args.no_table:
        t = time.perf_counter()
        run = run_table()
        print(f"qcar-plant table (60 lanes x 100 s, 10 kHz): simulation {run.wall_s:.1f} s, "
              f"total {time.perf_counter() - t:.1f} s wall")


if __name__ == "__main__":
    main()
