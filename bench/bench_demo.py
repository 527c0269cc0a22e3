#!/usr/bin/env python3
"""The demo's bench run, N times in a row: is it valid, and what did the plant and the host lose?

Run: ``python bench/bench_demo.py [--runs 10] [--gains FILE] [--record]``. Prints a table; asserts nothing.

Each run is what ``./scripts/demo`` runs after its design step (``qcar-bench --scenario iso_c_physical``,
1 kHz, the plant and the controller as processes on the tier-2 bus in a private netns) with the given gains
(default: the shipped paper K_a; the demo's own design behaves alike on the bus). Per run: the verdict,
the plant's overruns (all, and those no witnessed host stall explains), the stall witness's lost cycles
and stall time, bus against offline, and the plant's frame work (wake-up to STATE sent).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=10, help="bench runs in a row (default 10)")
    ap.add_argument("--gains", default="qcar_model/data/paper_Ka.toml", help="gains file (default paper K_a)")
    ap.add_argument("--scenario", default="iso_c_physical", help="scenario (default iso_c_physical, the demo's)")
    ap.add_argument("--record", action="store_true", help="record each run too, as the demo does (qcar-record)")
    args = ap.parse_args()
    print(f"{'run':>4}  {'verdict':<8}{'plant overruns %':>17}{'unexplained %':>15}{'witness lost %':>16}"
          f"{'stall ms':>10}{'bus vs off':>11}{'work p50/p99 us':>17}")
    valid = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(1, args.runs + 1):
            out = Path(tmp) / f"run{i}"
            cmd = [sys.executable, "-m", "hil.cli", "--gains", args.gains, "--scenario", args.scenario,
                   "--out", str(out), "--json", "--allow-uncertified", *(["--record"] if args.record else [])]
            r = subprocess.run(cmd, capture_output=True, text=True)
            lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
            if r.returncode not in (0, 3) or not lines:
                print(f"{i:>4}  FAILED (exit {r.returncode}): {(r.stderr.strip().splitlines() or [''])[-1]}")
                continue
            res = json.loads(lines[-1])
            v, h, work = res["verdict"], res["host"] or {}, res["plant"].get("frame_work_us") or {}
            valid += bool(res["valid"])
            print(f"{i:>4}  {'valid' if res['valid'] else 'INVALID':<8}{100 * v['plant_overrun_ratio']:>17.2f}"
                  f"{100 * v['plant_unexplained_ratio']:>15.2f}{100 * (h.get('lost_ratio_worst_cpu') or 0):>16.2f}"
                  f"{1e3 * (h.get('stall_s') or 0):>10.0f}{100 * res['bus_vs_offline']:>10.1f}%"
                  f"{work.get('p50', 0):>10.0f}/{work.get('p99', 0):.0f}"
                  + ("" if res["valid"] else "   " + "; ".join(v["reasons"])))
    print(f"valid: {valid} of {args.runs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
