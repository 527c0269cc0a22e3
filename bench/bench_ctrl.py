#!/usr/bin/env python3
"""Controller timing on this machine: qcar-ctrl against qcar-plant (two processes, private netns).

Run as root: ``python bench/bench_ctrl.py [--duration 10]``. First the floor: a bare
python-can ping-pong between two SCHED_FIFO processes in the same kind of private
namespace (``bench/pingpong.py``). Then, for each configuration (default scheduling;
SCHED_FIFO + mlockall + gc.freeze; the same with ``--fixed-phase``), it runs
``qcar-bench`` on the ISO C scenario and prints the state-to-command latency as the
plant sees it (STATE sent to FORCE_CMD received: the same round trip as the ping-pong),
the controller's own figure (state received to command sent), the wake-up jitter, the
compute time and the overruns, and the ratios to the ping-pong; and what the controller
cost, from its own ``--stats-json``: its loop thread's CPU time per cycle (p50/p99, from the
thread's CPU clock, not wall time), its whole process's CPU per cycle (every thread, as /proc
counts it) and its resident memory. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CONFIGS = {
    "SCHED_OTHER": ["--ctrl-opt=--no-gc-freeze"],
    "SCHED_OTHER + gc.freeze": [],
    "SCHED_FIFO 50 + mlockall + gc.freeze": ["--ctrl-opt=--sched-fifo=50", "--ctrl-opt=--mlockall"],
    "the same, --fixed-phase": ["--ctrl-opt=--sched-fifo=50", "--ctrl-opt=--mlockall", "--ctrl-opt=--fixed-phase"],
}
#: The plant as deployed beside the controller (both SCHED_FIFO), for every configuration.
PLANT = ["--plant-opt=--sched-fifo=50", "--plant-opt=--mlockall"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--gains", default="qcar_model/data/paper_Ka.toml")
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    pp = subprocess.run([sys.executable, str(Path(__file__).with_name("pingpong.py")), "--json"],
                        capture_output=True, text=True)
    floor = json.loads(pp.stdout) if pp.returncode == 0 else None
    if floor is None:
        print(f"ping-pong failed: {pp.stderr.strip()}")
    else:
        print(f"floor: bare ping-pong RTT p50/p99/max {floor['p50']:.0f} / {floor['p99']:.0f} / {floor['max']:.0f} us")
    print(f"{'configuration':<40}{'plant-side RTT p50/p99 us':>27}{'x floor':>14}{'ctrl latency p50/p99':>22}"
          f"{'jitter p99':>12}{'compute p99':>13}{'early':>8}{'overruns':>16}{'loop CPU/cycle p50/p99':>24}"
          f"{'process CPU/cycle':>19}{'RSS MB':>8}")
    for name, opts in CONFIGS.items():
        with tempfile.TemporaryDirectory() as d:
            sc = Path(d) / "s.toml"
            sc.write_text(Path("plant_emulator/scenarios/iso_c_physical.toml").read_text()
                          .replace("duration = 10.0", f"duration = {args.duration}"))
            r = subprocess.run([sys.executable, "-m", "hil.cli", "--gains", args.gains, "--scenario",
                                str(sc), "--out", d, "--json", "--allow-uncertified", *PLANT, *opts],
                               capture_output=True, text=True)
            if r.returncode not in (0, 3):  # 3: INVALID (the plant overran): figures shown, marked
                print(f"{name:<40} failed: {r.stderr.strip().splitlines()[-1]}")
                continue
            score = json.loads(r.stdout)
            if not score["valid"]:
                name += f" (INVALID: plant {score['plant_overrun_ratio'] * 100:.1f} %)"
        c, rt = score["ctrl"], score["plant"].get("answer_latency_us") or {}
        lat, jit, comp = c["latency_us"], c["jitter_us"], c["compute_us"]
        cpu, mem = c.get("cpu") or {}, c.get("memory") or {}
        per = cpu.get("loop_us_per_cycle") or {}
        ratio = (f"{rt['p50'] / floor['p50']:.2f} / {rt['p99'] / floor['p99']:.2f}"
                 if floor and rt.get("p50") else "-")
        print(f"{name:<40}{rt.get('p50') or 0:>15.0f} / {rt.get('p99') or 0:>8.0f}{ratio:>14}"
              f"{lat['p50']:>13.0f} / {lat['p99']:>6.0f}{jit['p99'] or 0:>12.0f}{comp['p99']:>13.0f}"
              f"{c.get('early_cycles', 0):>8}{c['overruns']:>7} ({c['overrun_ratio'] * 100:.2f} %)"
              f"{per.get('p50') or 0:>15.0f} / {per.get('p99') or 0:>6.0f}"
              f"{cpu.get('process_us_per_cycle') or 0:>16.0f} us{(mem.get('rss_kb') or 0) / 1024:>8.0f}")


if __name__ == "__main__":
    main()
