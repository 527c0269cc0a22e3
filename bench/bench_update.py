#!/usr/bin/env python3
"""Cost of one ``SuspensionController.update()`` (the real-time method) without any bus.

Run: ``python bench/bench_update.py [--cycles 20000] [--profile]``. Feeds pre-encoded STATE
frames every cycle and MASS frames every 10th, as the plant does, and prints the
mean and percentiles of the per-cycle time; ``--profile`` adds the top of a cProfile.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from can_db import Corner, MassFrame, StateFrame, encode
from controller.core import ControllerParams, SuspensionController
from qcar_model.gainsfile import load_gains
from qcar_rt.stats import Histogram


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--gains", default="qcar_model/data/paper_Ka.toml")
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    period = 1e-3
    frames: list[list[tuple[int, bytes, float]]] = []
    for k in range(args.cycles):
        t_rx = k * period + 1e-4
        fr = [(*encode(StateFrame(0.01, 0.001, 0.1, 0.2), Corner.FL, k), t_rx)]
        if k % 10 == 0:
            fr.append((*encode(MassFrame(973.0, 114.0), Corner.FL, k // 10), t_rx))
        frames.append(fr)

    def controller() -> SuspensionController:
        c = SuspensionController(load_gains(args.gains), ControllerParams(corner=Corner.FL, rate=1 / period))
        c.configure()
        c.activate(0.0)
        return c

    c = controller()
    samples = Histogram()
    for k in range(args.cycles):
        t0 = time.perf_counter_ns()
        c.update(k * period + 2e-4, period, frames[k])
        samples.add((time.perf_counter_ns() - t0) / 1e9)
    s = samples.summary(1e6)
    print(f"update(): {args.cycles} cycles, final mode {c.mode.name}, active cycles {c.active_cycles}")
    print(f"  per cycle p50/p99/max {s['p50']:.1f} / {s['p99']:.1f} / {s['max']:.1f} us")
    if args.profile:
        c = controller()
        prof = cProfile.Profile()
        prof.enable()
        for k in range(args.cycles):
            c.update(k * period + 2e-4, period, frames[k])
        prof.disable()
        pstats.Stats(prof).sort_stats("cumulative").print_stats(15)


if __name__ == "__main__":
    main()
