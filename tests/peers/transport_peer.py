"""Tier-2 peer: plays a plant (valid STATE at 1 kHz, MASS at 100 Hz) and injects bad frames of one kind between them.

    transport_peer.py KIND --group G --port P [--duration 3] [--count N]

KIND: ``garbage`` (datagrams that are not python-can messages), ``dlc`` (a message whose
dlc differs from len(data)), ``fd`` (CAN FD frames with a STATE id), ``error`` (error
frames carrying a valid STATE payload), ``remote`` (remote frames with the STATE id),
``burst`` (10,000 garbage datagrams within 100 ms). One bad frame follows each valid
state (``burst``: 100 after each of 100 states). Prints one JSON line: what it sent,
and ``send_gaps``: the [start, end] (monotonic s) of every gap over ``GAP_S`` between
two of its own STATE frames (this peer was late: the controller is not to blame).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time

import can
import msgpack

from can_db import Corner, Kind, MassFrame, StateFrame, encode
from can_db.bus import open_bus
from qcar_rt.clock import now_ns, sleep_until

C = Corner.FL
GAP_S = 0.002


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("kind", choices=("garbage", "dlc", "fd", "error", "remote", "burst"))
    ap.add_argument("--group", required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--duration", type=float, default=3.0)
    args = ap.parse_args()
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
    bus = open_bus(args.group, "udp_multicast", [Kind.FORCE_CMD.frame_id(C)], port=args.port)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    sid = Kind.STATE.frame_id(C)
    dlc_bad = msgpack.packb({"timestamp": 0.0, "arbitration_id": sid, "is_extended_id": False, "is_remote_frame": False,
                             "is_error_frame": False, "channel": None, "dlc": 8, "data": b"\x01\x02\x03",
                             "is_fd": False, "bitrate_switch": False, "error_state_indicator": False})

    def bad(n: int) -> None:
        for _ in range(n):
            if args.kind in ("garbage", "burst"):
                raw.sendto(b"\xc1 not a python-can message \xff", (args.group, args.port))
            elif args.kind == "dlc":
                raw.sendto(dlc_bad, (args.group, args.port))
            elif args.kind == "fd":
                bus.send(can.Message(arbitration_id=sid, data=bytes(12), is_extended_id=False, is_fd=True))
            elif args.kind == "error":
                bus.send(can.Message(arbitration_id=sid, data=encode(StateFrame(0.1, 0.01, 1.0, 1.0), C, 0)[1],
                                     is_extended_id=False, is_error_frame=True))
            else:
                bus.send(can.Message(arbitration_id=sid, dlc=8, is_extended_id=False, is_remote_frame=True))

    period = 1_000_000
    start = now_ns() + period
    frames = round(args.duration * 1000)
    injected = states = masses = 0
    last_state = 0.0
    send_gaps: list[tuple[float, float]] = []
    burst_from = frames // 2
    for k in range(frames):
        sleep_until(start + k * period)
        bus.send(can.Message(arbitration_id=sid, data=encode(StateFrame(0.0, 0.0, 0.0, 0.0), C, k % 16)[1],
                             is_extended_id=False))
        states += 1
        t = time.monotonic()
        if last_state and t - last_state > GAP_S:
            send_gaps.append((last_state, t))
        last_state = t
        if k % 10 == 0:
            fid, payload = encode(MassFrame(973.0, 114.0), C, (k // 10) % 16)
            bus.send(can.Message(arbitration_id=fid, data=payload, is_extended_id=False))
            masses += 1
        if k < 500:  # the controller reaches ACTIVE first
            continue
        n = (100 if burst_from <= k < burst_from + 100 else 0) if args.kind == "burst" else 1
        bad(n)
        injected += n
    time.sleep(0.2)
    bus.shutdown()
    print(json.dumps({"states": states, "masses": masses, "injected": injected, "last_state": last_state,
                      "send_gaps": send_gaps}), flush=True)


if __name__ == "__main__":
    main()
