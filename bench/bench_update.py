#!/usr/bin/env python3
"""Cost of one ``SuspensionController.update()`` (the real-time method) without any bus.

Run: ``python bench/bench_update.py [--cycles 20000] [--profile]``. Feeds pre-encoded STATE
frames every cycle and MASS frames every 10th, as the plant does, and prints the
mean and percentiles of the per-cycle time; ``--profile`` adds the top of a cProfile.
Beside it, the cantools floor: decoding the same frames and encoding one FORCE_CMD with cantools,
interleaved cycle by cycle, and the same controller with the actuator-health estimator
(``controller.health``) replaced by a no-op: the estimator's share of the cycle. Prints figures;
asserts nothing.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import numpy as np

from can_db import Corner, Kind, MassFrame, StateFrame, database, encode
from controller.core import ControllerParams, SuspensionController
from qcar_model.gainsfile import load_gains


class CantoolsFloor:
    """One cycle's cantools work: decode the cycle's frames, encode one FORCE_CMD (no E2E, no law)."""

    def __init__(self) -> None:
        db = database()
        self.cmd_msg = db.get_message_by_frame_id(Kind.FORCE_CMD.frame_id(Corner.FL))
        self.cmd = {"crc": 0, "counter": 0, "mode": 1, "force": 123.25, "state_counter": 3, "saturated": 0,
                    "premise_clamped": 0, "delay_exceeded": 0, "stale": 0, "fallback": 0, "premise_mismatch": 0}
        self.msgs = {m.frame_id: m for m in db.messages}

    def __call__(self, frames: list[tuple[int, bytes, float]]) -> None:
        for fid, payload, _ in frames:
            self.msgs[fid].decode(payload, decode_choices=False, scaling=True)
        self.cmd_msg.encode(self.cmd, scaling=True, padding=False, strict=True)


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

    class NoHealth:
        def update(self, *args: float) -> None:
            pass

        def command(self, t: float, u: float, usable: bool) -> None:
            pass

    c = controller()
    bare = controller()
    bare.health = NoHealth()  # type: ignore[assignment]
    floor = CantoolsFloor()
    took = np.empty((args.cycles, 3))
    for k in range(args.cycles):  # interleaved cycle by cycle, so machine noise hits every figure alike
        t0 = time.perf_counter_ns()
        c.update(k * period + 2e-4, period, frames[k])
        t1 = time.perf_counter_ns()
        floor(frames[k])
        t2 = time.perf_counter_ns()
        bare.update(k * period + 2e-4, period, frames[k])
        t3 = time.perf_counter_ns()
        took[k] = t1 - t0, t2 - t1, t3 - t2
    took /= 1e3  # us, exact percentiles (a benchmark may sort)
    s = {q: float(v) for q, v in zip(("p50", "p99", "max"), np.percentile(took[:, 0], [50, 99, 100]), strict=True)}
    ref = {q: float(v) for q, v in zip(("p50", "p99"), np.percentile(took[:, 1], [50, 99]), strict=True)}
    print(f"update(): {args.cycles} cycles, final mode {c.mode.name}, active cycles {c.counts.active_cycles}")
    print(f"  per cycle p50/p99/max {s['p50']:.1f} / {s['p99']:.1f} / {s['max']:.1f} us")
    print(f"  cantools decode(STATE) + encode(FORCE_CMD) of the same frames: p50/p99 {ref['p50']:.1f} / "
          f"{ref['p99']:.1f} us; update() p50 = {s['p50'] / ref['p50']:.2f} x that")
    b50, b99 = (float(v) for v in np.percentile(took[:, 2], [50, 99]))
    print(f"  without the health estimator: p50/p99 {b50:.1f} / {b99:.1f} us; the estimator adds "
          f"{s['p50'] - b50:.1f} us at p50 (health: m_a {c.health.m_a:.3f}, {c.health.samples} samples)")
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
