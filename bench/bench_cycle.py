#!/usr/bin/env python3
"""Where a controller cycle's CPU goes: stage by stage, from the loop thread's CPU clock, and sampled.

Run as root: ``python bench/bench_cycle.py [--duration 10] [--rate 1000] [--py-spy 8]
[--only quarter,quarter-telemetry,full,full-law]``. Each configuration runs ``qcar-bench``
(plant and controllers as separate processes on the tier-2 bus, SCHED_FIFO + mlockall as
deployed) with ``--ctrl-opt=--profile-cycle``, and prints for one controller (FL) what its
``--stats-json`` says:

* ``cycle_profile``: the loop thread's CPU per stage of a cycle (mean, p50, p99 in µs, and the
  share of the mean cycle), stage by stage as ``controller.service.PROFILE_STAGES`` names them
  (the wait includes the wake-up's own CPU: tens of µs on a VM);
* the loop thread's CPU per cycle (p50/p99/mean, from output to output) and the whole process's
  (every thread, as /proc counts it), and the four controllers' CPU as a share of one CPU.

Configurations: ``quarter`` (one STATE a cycle, telemetry off), ``quarter-telemetry`` (the same
with ``--record``: telemetry rows on the loop), ``full`` (four corners on the CAN FD bus, their
corner designs) and ``full-law`` (the four corners on the vehicle law: four STATE frames and three
peers' FORCE_CMD a cycle).

``--py-spy S`` also samples the FL controller with py-spy for S seconds of its run (installed into
this interpreter's environment if missing: the ``profile`` extra) and prints where the samples
fell, by function (py-spy counts a sample wherever the thread is not idle to the OS, so the waits'
wake-ups show as ``sleep_until`` / ``wait``). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import collections
import importlib.util
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
LAW = "qcar_model/data/full_vehicle_law.toml"
CONFIGS: dict[str, list[str]] = {
    "quarter": ["--gains", "qcar_model/data/paper_Ka.toml", "--allow-uncertified"],
    "quarter-telemetry": ["--gains", "qcar_model/data/paper_Ka.toml", "--allow-uncertified", "--record"],
    "full": ["--vehicle", "full"],
    "full-law": ["--vehicle", "full", "--vehicle-law", LAW],
}
PY_SPY = "py-spy>=0.4,<0.5"


def py_spy() -> str | None:
    """The py-spy executable, installed with pip (the ``profile`` extra) if this environment lacks it."""
    exe = Path(sys.executable).with_name("py-spy")
    if not exe.exists() and shutil.which("py-spy") is None:
        print(f"installing {PY_SPY} (the profile extra) ...", flush=True)
        r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", PY_SPY], capture_output=True, text=True)
        if r.returncode != 0:
            print(f"py-spy could not be installed: {r.stderr.strip().splitlines()[-1:]}")
            return None
    return str(exe) if exe.exists() else shutil.which("py-spy")


def controller_pid(corner: str | None, timeout_s: float = 60.0) -> int | None:
    """The pid of the running ``controller.cli`` (of ``corner``, if given), once it is up."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for p in Path("/proc").iterdir():
            if not p.name.isdigit():
                continue
            try:
                argv = (p / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"controller.cli" in argv and (corner is None or corner.encode() in argv):
                return int(p.name)
        time.sleep(0.2)
    return None


def sample(exe: str, pid: int, seconds: float, out: Path) -> collections.Counter[str]:
    """py-spy's samples of ``pid`` over ``seconds``, counted by the innermost function."""
    raw = out / "py-spy.txt"
    subprocess.run([exe, "record", "-p", str(pid), "-r", "1000", "-d", str(max(1, round(seconds))), "-f", "raw",
                    "-o", str(raw), "--nonblocking"], capture_output=True, text=True)
    leaf: collections.Counter[str] = collections.Counter()
    if raw.exists():
        for line in raw.read_text().splitlines():
            stack, _, n = line.rpartition(" ")
            frame = stack.split(";")[-1]
            leaf[frame.split(" (")[0] + " (" + frame.split(" (")[-1].split(":")[0] + ")"] += int(n)
    return leaf


def show(name: str, stats: dict[str, Any], all_stats: list[dict[str, Any]], wall: float) -> None:
    cpu = stats.get("cpu") or {}
    per = cpu.get("loop_us_per_cycle") or {}
    prof = stats.get("cycle_profile") or {}
    shares = [s.get("cpu", {}).get("process_share") or 0.0 for s in all_stats]
    print(f"\n== {name}: {stats['cycles']} cycles, overruns {stats['overruns']} "
          f"({stats['overrun_ratio'] * 100:.2f} %), {len(all_stats)} controller(s) took "
          f"{sum(shares) * 100:.0f} % of one CPU")
    print(f"   loop thread CPU per cycle p50 / p99 / mean {per.get('p50') or 0:.0f} / {per.get('p99') or 0:.0f} / "
          f"{per.get('mean') or 0:.0f} us; the whole process {cpu.get('process_us_per_cycle') or 0:.0f} us a cycle")
    print(f"   {'stage':<28}{'mean us':>9}{'p50':>8}{'p99':>8}{'share':>8}")
    for stage, s in prof.items():
        print(f"   {stage:<28}{s['mean'] or 0:>9.1f}{s['p50'] or 0:>8.1f}{s['p99'] or 0:>8.1f}"
              f"{(s['share'] or 0) * 100:>7.1f}%")
    print(f"   {'sum of the stages':<28}{sum((s['mean'] or 0) for s in prof.values()):>9.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds a configuration runs (default 10)")
    ap.add_argument("--rate", type=float, default=1000.0, help="loop rate, Hz (default 1000)")
    ap.add_argument("--only", default=",".join(CONFIGS), help=f"comma-separated, of {', '.join(CONFIGS)}")
    ap.add_argument("--py-spy", type=float, default=0.0, metavar="S",
                    help="also sample the FL controller with py-spy for S seconds (0: not)")
    args = ap.parse_args()
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    bad = [n for n in names if n not in CONFIGS]
    if bad:
        ap.error(f"--only: unknown configuration {', '.join(bad)}; expected some of {', '.join(CONFIGS)}")
    exe = py_spy() if args.py_spy > 0 else None
    for name in names:
        opts = CONFIGS[name]
        if "--record" in opts and importlib.util.find_spec("rerun") is None:
            print(f"\n== {name}: skipped (needs the record extra: rerun-sdk)")
            continue
        with tempfile.TemporaryDirectory() as d:
            out = Path(d)
            full = "--vehicle" in opts
            scenario = [] if full else ["--scenario", "plant_emulator/scenarios/iso_c_physical.toml"]
            argv = [sys.executable, "-m", "hil.cli", *opts, *scenario, "--duration", str(args.duration),
                    "--rate", str(args.rate), "--out", d, "--ctrl-opt=--profile-cycle"]
            started = time.monotonic()
            bench = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            leaf: collections.Counter[str] = collections.Counter()
            if exe is not None:
                pid = controller_pid("FL" if full else None)
                if pid is not None:
                    time.sleep(min(2.0, args.duration / 4))
                    leaf = sample(exe, pid, min(args.py_spy, args.duration / 2), out)
            _, err = bench.communicate()
            wall = time.monotonic() - started
            files = sorted(out.glob("ctrl-stats*.json"))
            if not files:
                print(f"\n== {name}: the bench failed: {(err.strip().splitlines() or ['no output'])[-1]}")
                continue
            stats = [json.loads(f.read_text()) for f in files]
            first = next((s for f, s in zip(files, stats, strict=True) if f.name.endswith("-FL.json")), stats[0])
            show(name, first, stats, wall)
            if leaf:
                total = sum(leaf.values())
                print(f"   py-spy: {total} samples of the FL controller while not idle, by function:")
                for fn, n in leaf.most_common(12):
                    print(f"     {n / total * 100:5.1f}%  {fn}")


if __name__ == "__main__":
    main()
