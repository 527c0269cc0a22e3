#!/usr/bin/env python3
"""Telemetry cost: bytes per second, publish cost per batch, recorder CPU share, and the loop's timing
without telemetry, with an unreachable zenoh peer and with a recorder frozen by SIGSTOP.

Run as root: ``python bench/bench_telemetry.py [--duration 10]``. It re-executes itself in a
private network namespace (``unshare -n``, only ``lo``). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from can_db.bus import only_lo, private_ns_possible, setup_lo

BUS = ["--interface", "udp_multicast", "--iface", "239.74.163.31", "--port", "43631"]
ZPORT = 47631


def run(tmp: Path, duration: float, tel: list[str], freeze: subprocess.Popen[str] | None) -> dict[str, Any]:
    sc = tmp / "s.toml"
    sc.write_text(Path("plant_emulator/scenarios/iso_c_physical.toml").read_text()
                  .replace("duration = 10.0", f"duration = {duration}"))
    stats = tmp / "ctrl.json"
    ctrl = subprocess.Popen([sys.executable, "-m", "controller.cli", *BUS, "--gains", "qcar_model/data/paper_Ka.toml",
                             "--allow-uncertified", "--stats-json", str(stats), *tel],
                            stderr=subprocess.PIPE, text=True)
    assert ctrl.stderr is not None
    for line in ctrl.stderr:
        if "ready:" in line:
            break
    plant = subprocess.Popen([sys.executable, "-m", "plant_emulator.cli", "run", *BUS, "--scenario", str(sc),
                              "--json", "--quiet", *tel], stdout=subprocess.PIPE, text=True)
    if freeze is not None:
        time.sleep(1.0)
        freeze.send_signal(signal.SIGSTOP)
    out, _ = plant.communicate()
    ctrl.send_signal(signal.SIGTERM)
    ctrl.communicate()
    return {"ctrl": json.loads(stats.read_text()), "plant": json.loads(out)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not args.inside:
        if not (only_lo() or private_ns_possible()):
            print("needs root (unshare -n) or a loopback-only namespace")
            return 2
        if not only_lo():
            return subprocess.run(["unshare", "-n", "--", sys.executable, *sys.argv, "--inside"]).returncode
    setup_lo()
    zc = ["--zenoh-connect", f"tcp/127.0.0.1:{ZPORT}"]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rows = {"no telemetry": run(tmp, args.duration, [], None),
                "unreachable zenoh peer": run(tmp, args.duration, ["--zenoh-connect", "tcp/127.0.0.1:9"], None)}
        rec = subprocess.Popen([sys.executable, "-m", "telemetry.recorder", "--out", str(tmp / "r.rrd"), "--listen",
                                f"tcp/127.0.0.1:{ZPORT}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert rec.stdout is not None and rec.stdout.readline().strip() == "ready"
        rows["recorder live"] = run(tmp, args.duration, zc, None)
        rec.send_signal(signal.SIGINT)
        _, rec_err = rec.communicate()
        rec2 = subprocess.Popen([sys.executable, "-m", "telemetry.recorder", "--out", str(tmp / "f.rrd"), "--listen",
                                 f"tcp/127.0.0.1:{ZPORT}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert rec2.stdout is not None and rec2.stdout.readline().strip() == "ready"
        rows["recorder frozen (SIGSTOP)"] = run(tmp, args.duration, zc, rec2)
        rec2.send_signal(signal.SIGCONT)
        rec2.send_signal(signal.SIGTERM)
        rec2.communicate()
    print(f"{'configuration':<28}{'ctrl overruns':>16}{'latency p50/p99/max us':>26}{'jitter p99 us':>15}")
    for name, r in rows.items():
        c = r["ctrl"]
        lat = c["latency_us"]
        print(f"{name:<28}{c['overruns']:>7} ({c['overrun_ratio'] * 100:.2f} %){lat['p50']:>10.0f}/{lat['p99']:>6.0f}/"
              f"{lat['max']:>7.0f}{c['jitter_us']['p99']:>15.0f}")
    live = rows["recorder live"]
    for src, st in (("ctrl", live["ctrl"]["telemetry"]), ("plant", live["plant"]["telemetry"])):
        cost = st["publish_cost_us"]
        print(f"{src} telemetry: {st['bytes'] / args.duration / 1e3:.1f} kB/s in {st['batches']} batches, publish "
              f"cost per batch p50/p99 {cost['p50']:.0f}/{cost['p99']:.0f} us, dropped rows {st['dropped_rows']}")
    m = re.search(r"CPU ([0-9.]+) %", rec_err)
    print(f"recorder CPU share: {m.group(1) if m else '?'} % of one core; {rec_err.strip().splitlines()[-1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
