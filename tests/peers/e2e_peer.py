"""Tier-2 peer for tests/test_tier2_e2e.py: one OS process per role on a shared bus.

``sender``: plays a plant; sends a scripted sequence of state frames with injected
corruptions and checks the force frames that come back. ``receiver``: plays a
controller; classifies every frame with the E2E receiver and answers each OK state
with a force command. Each prints one JSON line with what it saw.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from can_db import Corner, E2EReceiver, ForceCommand, Kind, Mode, StateFrame, encode
from can_db.bus import LatestSender, open_bus

SID = Kind.STATE.frame_id(Corner.FL)
FID = Kind.FORCE_CMD.frame_id(Corner.FL)
UNKNOWN = 0x7FF


def state(counter: int) -> bytes:
    return encode(StateFrame(0.001 * counter, -0.002, 0.05, -0.1), Corner.FL, counter)[1]


def script() -> list[tuple[str, int, bytes, float]]:
    """(label, frame id, payload, pause after) in send order."""
    steps: list[tuple[str, int, bytes, float]] = [("good", SID, state(k), 0.002) for k in range(20)]
    bad = bytearray(state(20))
    bad[3] ^= 0x10
    steps += [
        ("crc", SID, bytes(bad), 0.002),
        ("good", SID, state(20), 0.002),
        ("repeat", SID, state(20), 0.002),
        ("skip", SID, state(22), 0.002),
        ("good", SID, state(23), 0.002),
        ("short", SID, state(24)[:7], 0.002),
        ("unknown", UNKNOWN, state(24), 0.002),
        ("good", SID, state(24), 0.5),  # silence: one TIMEOUT at the receiver
    ]
    steps += [("good", SID, state(k), 0.002) for k in range(25, 30)]
    return steps


def run_sender(args: argparse.Namespace) -> dict[str, object]:
    bus = open_bus(args.group, "udp_multicast", [FID], port=args.port)
    tx = LatestSender(bus)
    rx = E2EReceiver([FID], t0=time.monotonic(), timeouts={FID: 10.0})
    echoes: list[int] = []
    def drain(until: float) -> None:
        while True:
            left = until - time.monotonic()
            msg = bus.recv(timeout=max(0.0, left))
            if msg is not None:
                got = rx.check(msg.arbitration_id, bytes(msg.data), time.monotonic())
                if isinstance(got.value, ForceCommand):
                    echoes.append(got.value.state_counter)
            if left <= 0:
                return
    for _, fid, payload, pause in script():
        tx.send(fid, payload)
        drain(time.monotonic() + pause)
    drain(time.monotonic() + 1.0)
    bus.shutdown()
    counts = rx.counts(FID)
    return {"sent": tx.sent, "drops": tx.drops, "force": {s.name: n for s, n in counts.items()}, "echoes": echoes}


def run_receiver(args: argparse.Namespace) -> dict[str, object]:
    bus = open_bus(args.group, "udp_multicast", [SID, UNKNOWN], port=args.port)
    tx = LatestSender(bus)
    rx = E2EReceiver([SID], t0=time.monotonic(), timeouts={SID: args.timeout})
    print("READY", flush=True)
    started = time.monotonic()
    first = last = None
    answered = 0
    while True:
        msg = bus.recv(timeout=0.01)
        now = time.monotonic()
        if first is not None:  # silence counts from the first frame: the sender starts later
            rx.poll(now)
        if msg is None:
            if last is not None and now - last > args.idle:
                break
            if first is None and now - started > args.deadline:
                break
            continue
        first = first or now
        last = now
        got = rx.check(msg.arbitration_id, bytes(msg.data), now)
        if isinstance(got.value, StateFrame) and got.counter is not None:
            tx.send(*encode(ForceCommand(-10.0 * got.counter, Mode.ACTIVE, got.counter), Corner.FL, answered))
            answered += 1
    bus.shutdown()
    counts = rx.counts()
    return {"answered": answered, "state": {s.name: n for s, n in counts.items()}}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["sender", "receiver"])
    p.add_argument("--group", default="239.74.163.1")
    p.add_argument("--port", type=int, default=43113)
    p.add_argument("--timeout", type=float, default=0.1, help="receiver E2E timeout (s)")
    p.add_argument("--idle", type=float, default=1.5, help="receiver exits after this much silence (s)")
    p.add_argument("--deadline", type=float, default=60.0)
    args = p.parse_args()
    out = run_sender(args) if args.role == "sender" else run_receiver(args)
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
