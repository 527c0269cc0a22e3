#!/usr/bin/env python3
"""Controller timing on this machine: qcar-ctrl against qcar-plant (two processes, private netns).

Run as root: ``python bench/bench_ctrl.py [--duration 10]``. For each configuration
(default scheduling; SCHED_FIFO + mlockall + gc.freeze) it runs ``qcar-bench`` on the
ISO C scenario and prints the state-to-command latency, the wake-up jitter, the compute
time and the overruns. Prints figures; asserts nothing.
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
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--gains", default="qcar_model/data/paper_Ka.toml")
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    print(f"{'configuration':<40}{'latency p50/p99/max us':>26}{'jitter p50/p99/max us':>26}"
          f"{'compute p99 us':>16}{'overruns':>14}")
    for name, opts in CONFIGS.items():
        with tempfile.TemporaryDirectory() as d:
            sc = Path(d) / "s.toml"
            sc.write_text(Path("plant_emulator/scenarios/iso_c_physical.toml").read_text()
                          .replace("duration = 10.0", f"duration = {args.duration}"))
            r = subprocess.run([sys.executable, "-m", "hil.cli", "--gains", args.gains, "--scenario",
                                str(sc), "--out", d, "--json", "--allow-uncertified", *opts],
                               capture_output=True, text=True)
            if r.returncode != 0:
                print(f"{name:<40} failed: {r.stderr.strip()}")
                continue
            c = json.loads(r.stdout)["ctrl"]
        lat, jit, comp = c["latency_us"], c["jitter_us"], c["compute_us"]
        print(f"{name:<40}{lat['p50']:>8.0f}/{lat['p99']:>6.0f}/{lat['max']:>8.0f}     "
              f"{jit['p50']:>8.0f}/{jit['p99']:>6.0f}/{jit['max']:>8.0f}{comp['p99']:>16.0f}"
              f"{c['overruns']:>7} ({c['overrun_ratio'] * 100:.2f} %)")


if __name__ == "__main__":
    main()
