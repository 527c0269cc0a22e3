#!/usr/bin/env python3
"""A 12-point ``qcar-synth sweep`` serial against a local Dask cluster of 2 workers: the wall times and the ratio.

Run: ``python bench/bench_campaign.py [--workers 2]`` (a few minutes). Each run writes to a fresh folder (no
resumption), the points are checked equal (gamma, margins, ride), the table printed. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
GRID = ["--dbar", "5ms,10ms,15ms,20ms", "--fault", "0.1:0.5,0.1:1,0.3:1"]  # 12 points


def sweep(out: Path, workers: int) -> tuple[float, dict[str, dict[str, Any]]]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "synth.cli", "sweep", *GRID, "--workers", str(workers), "--out",
                        str(out)], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(r.stderr)
    pts = {}
    for line in (out / "points.jsonl").read_text().splitlines():
        rec = json.loads(line)
        res = rec["result"]
        res.pop("seconds")
        pts[rec["key"]] = res
    return wall, pts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t1, a = sweep(Path(tmp) / "serial", 1)
        tn, b = sweep(Path(tmp) / "dask", args.workers)
    assert len(a) == 12 and a == b, "the parallel points differ from the serial ones"
    print("| run | points | wall (s) |")
    print("| --- | --- | --- |")
    print(f"| serial (--workers 1) | {len(a)} | {t1:.1f} |")
    print(f"| local Dask cluster, {args.workers} workers | {len(b)} | {tn:.1f} |")
    print(f"speed-up {t1 / tn:.2f}x; every point equal to the serial run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
