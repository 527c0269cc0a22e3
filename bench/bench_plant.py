#!/usr/bin/env python3
"""Emulator speed per kernel: offline runs, the bus plant's cost per frame, and the table's wall time.

Run: ``python bench/bench_plant.py [--no-table] [--kernels compiled,frame] [--bus-runs N]``. Prints figures;
asserts nothing.

* offline closed loop: paper K_a, ISO road, the paper's masses and delay, 10 s simulated,
  1 and 60 lanes, 10 and 20 kHz internal rate (simulated seconds per wall second; the
  compiled kernel's best and median of 7 runs, the numpy kernels' one run);
* the bus plant's physics per 1 ms frame, as ``busmode`` drives it (a command pushed,
  ``advance()``, ``prepare()`` in the slack), chunk builds included: p50, p99, mean;
* ``qcar-plant table`` (60 lanes x 100 s at 10 kHz);
* ``--bus-runs N``: the bus plant's whole frame, wake-up to STATE sent (``frame_work_us``), in N real
  ``qcar-bench`` runs (plant and controller as processes on the tier-2 bus, paper K_a, ISO C, 10 s), each beside
  the stall witness's figures for the same seconds: a frame figure on a host in a storm is not the plant's own.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from plant_emulator import compiled
from plant_emulator.offline import Passive, Pdc, simulate
from plant_emulator.profiles import Fault
from plant_emulator.roads import PAPER_SPEED, iso_road
from plant_emulator.sim import QuarterCarSim, Setup
from plant_emulator.table import run_table
from qcar_model.gainsfile import load_gains
from qcar_model.vehicle import paper_vehicle

#: Offline runs are timed this many times each; the figures are the best and the median (a shared
#: host's noise only ever adds time, so the best is the kernel's own cost, the median what a user sees).
REPEATS = 7


def offline_speed(lanes: int, duration: float, substeps: int, kernel: str) -> tuple[float, float]:
    """(best, median) simulated seconds per wall second of :data:`REPEATS` runs."""
    v = paper_vehicle()
    ka = load_gains("qcar_model/data/paper_Ka.toml")
    road = iso_road([256e-6] * lanes, PAPER_SPEED, duration, list(range(lanes)))
    setup = Setup(v, road=road, fault=Fault.constant(0.3), duration=duration, substeps=substeps, kernel=kernel)
    ctrl = Pdc.from_files([ka] * lanes)
    walls = []
    for _ in range(REPEATS if kernel == "compiled" else 1):
        t = time.perf_counter()
        simulate(setup, ctrl)
        walls.append(time.perf_counter() - t)
    return duration / min(walls), duration / float(np.median(walls))


def bus_frame_cost(kernel: str, frames: int = 5000) -> tuple[float, float, float]:
    """(p50, p99, mean) us of one frame of the bus plant's physics, command in, slack work included."""
    setup = Setup(paper_vehicle(), road=iso_road([256e-6], PAPER_SPEED, frames * 1e-3 + 1.0, [0]),
                  fault=Fault.constant(0.3), duration=frames * 1e-3, kernel=kernel)
    sim = QuarterCarSim(setup, lanes=1)
    ka = load_gains("qcar_model/data/paper_Ka.toml").gains
    cost = np.empty(frames)
    for k in range(frames):
        t = time.perf_counter()
        sim.actuator.command(sim.t, float(ka[0] @ sim.x[:, 0]))
        sim.advance()
        sim.prepare()
        cost[k] = time.perf_counter() - t
    us = cost[100:] * 1e6  # past the first chunk and the warm-up
    return float(np.percentile(us, 50)), float(np.percentile(us, 99)), float(np.mean(us))


def bus_frame_work(runs: int) -> None:
    """Frame work of the bus plant (wake-up to STATE sent) in ``runs`` real bench runs, beside the witness."""
    print(f"== bus plant, wake-up to STATE sent, {runs} qcar-bench runs (paper K_a, iso_c_physical, 1 kHz)")
    print(f"  {'run':>4}{'work p50 us':>13}{'p99 us':>9}{'ahead %':>9}{'overruns %':>12}{'witness lost %':>16}"
          f"{'stall ms':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(1, runs + 1):
            out = Path(tmp) / f"run{i}"
            r = subprocess.run([sys.executable, "-m", "hil.cli", "--gains", "qcar_model/data/paper_Ka.toml",
                                "--allow-uncertified", "--out", str(out), "--json"], capture_output=True, text=True)
            lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
            if not lines:
                print(f"  {i:>4}  failed (exit {r.returncode}): {r.stderr.strip().splitlines()[-1:]}")
                continue
            res = json.loads(lines[-1])
            p, h = res["plant"], res["host"] or {}
            work = p.get("frame_work_us") or {}
            frames = (res["plant_frames"]["sent"]["STATE"] + (p.get("overruns") or 0)) or 1
            print(f"  {i:>4}{work.get('p50', float('nan')):>13.0f}{work.get('p99', float('nan')):>9.0f}"
                  f"{100 * (p.get('frames_ahead') or 0) / frames:>9.1f}{100 * (p.get('overrun_ratio') or 0):>12.2f}"
                  f"{100 * (h.get('lost_ratio_worst_cpu') or 0):>16.2f}{1e3 * (h.get('stall_s') or 0):>10.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--no-table", action="store_true", help="skip the table (the slowest figure)")
    ap.add_argument("--kernels", default="compiled,frame", help="comma-separated kernels (default compiled,frame)")
    ap.add_argument("--bus-runs", type=int, default=0, help="also time the bus plant's frame in N bench runs")
    ap.add_argument("--bus-only", action="store_true", help="only the --bus-runs figures")
    args = ap.parse_args()
    if args.bus_runs:
        bus_frame_work(args.bus_runs)
    if args.bus_only:
        return
    kernels = [k for k in args.kernels.split(",") if k != "compiled" or compiled.available()]
    if "compiled" in kernels:
        print(f"numba kernels loaded in {compiled.compile_all():.2f} s (compiled on the first run after an install)")
    for kernel in kernels:
        print(f"== kernel {kernel}")
        print("  offline closed loop (paper K_a, ISO road, paper masses and delay), 10 s simulated")
        for lanes in (1, 60):
            for sub in (10, 20):
                r, med = offline_speed(lanes, 10.0, sub, kernel)
                print(f"    lanes {lanes:>3}  {sub * 1000:>6} Hz internal: {r:8.1f} sim s / wall s "
                      f"({r * lanes:9.1f} lane-s / s), {1e6 / (r * 1000):7.2f} us per 1 ms frame; "
                      f"median {med:8.1f}")
        if kernel == "compiled" and hasattr(os, "sched_setaffinity"):
            # a shared host's vCPUs are not equal: one can run at half speed for minutes while the other
            # does not (seen here: 650x on one, 1190x on the other, in the same second); say which is which
            mask = os.sched_getaffinity(0)
            try:
                per = []
                for cpu in sorted(mask):
                    os.sched_setaffinity(0, {cpu})
                    per.append(f"CPU {cpu} {offline_speed(1, 10.0, 10, kernel)[0]:.0f}x")
            finally:
                os.sched_setaffinity(0, mask)
            print(f"    lanes   1   10000 Hz internal, pinned to each CPU (best of {REPEATS}): {', '.join(per)}")
        t = time.perf_counter()
        simulate(Setup(paper_vehicle(), duration=10.0, kernel=kernel), Passive(1))
        print(f"    passive, sine road, 1 lane: {10.0 / (time.perf_counter() - t):.1f} sim s / wall s")
        p50, p99, mean = bus_frame_cost(kernel)
        print(f"  bus plant physics per 1 ms frame (command, advance, prepare): p50 {p50:.1f} us, p99 {p99:.1f} us, "
              f"mean {mean:.1f} us")
        if not args.no_table:
            t = time.perf_counter()
            run = run_table(kernel=kernel)
            print(f"  qcar-plant table (60 lanes x 100 s, 10 kHz): simulation {run.wall_s:.1f} s, "
                  f"total {time.perf_counter() - t:.1f} s wall")


if __name__ == "__main__":
    main()
