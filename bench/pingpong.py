#!/usr/bin/env python3
"""The floor for state -> command latency: a bare python-can ping-pong between two processes.

Run as root: ``python bench/pingpong.py [--count 5000] [--sched-fifo 50]``. In a private
network namespace (it makes one with ``unshare -n`` when it is not in one), a child
process echoes every frame it receives on python-can ``udp_multicast``; this process
sends a frame, waits for the echo, and records the round trip (the same bus, the same
kind of processes and scheduling as qcar-plant and qcar-ctrl, none of their work).
Prints the RTT p50/p99/max in microseconds (``--json``: as JSON). Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

GROUP, PORT = "239.74.163.77", 43777
PING_ID, PONG_ID = 0x7F0, 0x7F1


def _bus() -> object:
    import can

    return can.Bus(interface="udp_multicast", channel=GROUP, port=PORT, receive_own_messages=False)


def _fifo(prio: int | None) -> None:
    if prio:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except OSError as exc:
            print(f"pingpong: SCHED_FIFO {prio} refused ({exc.strerror}); SCHED_OTHER", file=sys.stderr)


def echo(prio: int | None) -> int:
    import can

    _fifo(prio)
    bus = _bus()
    assert isinstance(bus, can.BusABC)
    print("ready", flush=True)
    while True:
        msg = bus.recv(timeout=5.0)
        if msg is None:
            return 0
        if msg.arbitration_id == PING_ID:
            bus.send(can.Message(arbitration_id=PONG_ID, data=msg.data, is_extended_id=False))


def ping(count: int, prio: int | None) -> dict[str, float]:
    import can

    child = subprocess.Popen([sys.executable, __file__, "--echo", *(["--sched-fifo", str(prio)] if prio else [])],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        _fifo(prio)
        bus = _bus()
        assert isinstance(bus, can.BusABC)
        rtt = []
        for k in range(count + 100):
            payload = k.to_bytes(8, "little")
            t0 = time.perf_counter_ns()
            bus.send(can.Message(arbitration_id=PING_ID, data=payload, is_extended_id=False))
            while True:
                msg = bus.recv(timeout=1.0)
                if msg is None or (msg.arbitration_id == PONG_ID and bytes(msg.data) == payload):
                    break
            if msg is not None and k >= 100:  # the first ones warm caches and sockets up
                rtt.append((time.perf_counter_ns() - t0) / 1e3)
            time.sleep(0.001)  # one exchange per ms, like the bus
        bus.shutdown()
    finally:
        child.kill()
        child.wait()
    a = np.asarray(rtt)
    return {"count": float(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=5000)
    ap.add_argument("--sched-fifo", type=int, default=50, help="priority of both processes (0: SCHED_OTHER)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        return echo(args.sched_fifo)
    sys.path.insert(0, str(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")))
    from can_db.bus import only_lo, setup_lo

    if not only_lo():
        if args.inside:
            raise SystemExit("pingpong: not in a private namespace")
        return subprocess.run(["unshare", "-n", "--", sys.executable, __file__, *sys.argv[1:], "--inside"]).returncode
    if args.inside:
        setup_lo()
    r = ping(args.count, args.sched_fifo or None)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"ping-pong RTT over udp_multicast ({int(r['count'])} exchanges): p50/p99/max "
              f"{r['p50']:.0f} / {r['p99']:.0f} / {r['max']:.0f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
