"""Tier-2 peers for the controller tests (one OS process each, udp_multicast in a private netns).

``observe``: records every frame on the bus (id, receive time, payload) until SIGTERM
or ``--duration``, then prints one JSON line. ``inject``: plays a plant whose state
is always zero, and every 50 ms injects a CRC-corrupted, a repeated (valid CRC, old
counter) and a wrong-sequence frame, each carrying a large state; prints the force
commands it got back and the controller's last status frame. ``steady``: plays a plant
whose state is always ``--state`` (1 kHz, MASS at 100 Hz) until SIGTERM or
``--duration``; prints every force command ``[t, mode, force]`` and every gains hash
CTRL_INFO carried ``[t, hash32]``.
"""

from __future__ import annotations

import argparse
import json
import signal
import time
from types import FrameType
from typing import Any

from can_db import Corner, E2EReceiver, Kind, MassFrame, StateFrame, decode, encode
from can_db.bus import BusReader, LatestSender, open_bus
from can_db.frames import CtrlInfo, CtrlStatus, ForceCommand

C = Corner.FL
ALL_IDS = [k.frame_id(C) for k in Kind]


def observe(args: argparse.Namespace) -> dict[str, Any]:
    bus = open_bus(args.group, "udp_multicast", ALL_IDS, port=args.port)
    stop = {"now": False}

    def on_term(signum: int, frame: FrameType | None) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_term)
    print(json.dumps({"ready": True}), flush=True)
    frames = []
    end = time.monotonic() + args.duration
    while not stop["now"] and time.monotonic() < end:
        msg = bus.recv(timeout=0.05)
        if msg is not None:
            frames.append([msg.arbitration_id, msg.timestamp, bytes(msg.data).hex()])
    bus.shutdown()
    return {"frames": frames}


#: A frame sent this long after the valid state before it (a stall of this process, 1 ms short of the E2E
#: timeout of 5 periods) may find the receiver timed out and re-synchronising: it is then accepted, not rejected.
STALL_S = 0.004


def inject(args: argparse.Namespace) -> dict[str, Any]:
    fid, cid = Kind.FORCE_CMD.frame_id(C), Kind.CTRL_STATUS.frame_id(C)
    bus = open_bus(args.group, "udp_multicast", [fid, cid], port=args.port)
    tx = LatestSender(bus)
    reader = BusReader(bus)
    rx = E2EReceiver([fid, cid], t0=time.monotonic(), timeouts={fid: 60.0, cid: 60.0})
    print(json.dumps({"ready": True}), flush=True)
    big = StateFrame(0.1, 0.01, 1.0, 1.0)
    counter = mcounter = 0
    injected = 0
    forces: list[tuple[str, float]] = []
    last_status: dict[str, Any] = {}
    t0 = time.monotonic()
    k = 0
    stalled = 0  # injections sent so long after the valid state before them that the E2E receiver may re-sync
    while time.monotonic() - t0 < args.duration:
        t_valid = time.monotonic()
        tx.send(*encode(StateFrame(0.0, 0.0, 0.0, 0.0), C, counter))
        last = counter
        counter = (counter + 1) % 16
        if k % 10 == 0:
            tx.send(*encode(MassFrame(973.0, 114.0), C, mcounter))
            mcounter = (mcounter + 1) % 16
        if k % 50 == 25 and forces:  # only once the controller answers
            bad = bytearray(encode(big, C, counter)[1])
            bad[4] ^= 0x21
            tx.send(Kind.STATE.frame_id(C), bytes(bad))  # CRC error
            tx.send(*encode(big, C, last))  # repeated counter, valid CRC
            injected += 2
            stalled += 2 if time.monotonic() - t_valid > STALL_S else 0
        if k % 50 == 40 and forces:
            counter = (counter + 5) % 16
            tx.send(*encode(big, C, counter))  # wrong sequence (frames "lost"): re-sync, value dropped
            counter = (counter + 1) % 16
            injected += 1
            stalled += 1 if time.monotonic() - t_valid > STALL_S else 0
        k += 1
        time.sleep(0.001)
        for msg in reader.drain():
            got = rx.check(msg.arbitration_id, bytes(msg.data), time.monotonic())
            if isinstance(got.value, ForceCommand):
                forces.append((got.value.mode.name, got.value.force))
            elif isinstance(got.value, CtrlStatus):
                last_status = {"mode": got.value.mode.name, "rejected": got.value.rejected}
    time.sleep(0.3)
    for msg in reader.drain():
        _, _, v = decode(msg.arbitration_id, bytes(msg.data))
        if isinstance(v, CtrlStatus):
            last_status = {"mode": v.mode.name, "rejected": v.rejected}
    bus.shutdown()
    return {"forces": forces, "injected": injected, "stalled": stalled, "status": last_status}


def steady(args: argparse.Namespace) -> dict[str, Any]:
    fid, iid = Kind.FORCE_CMD.frame_id(C), Kind.CTRL_INFO.frame_id(C)
    bus = open_bus(args.group, "udp_multicast", [fid, iid], port=args.port)
    tx = LatestSender(bus)
    reader = BusReader(bus)
    stop = {"now": False}

    def on_term(signum: int, frame: FrameType | None) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_term)
    x = StateFrame(*(float(v) for v in args.state.split(",")))
    print(json.dumps({"ready": True}), flush=True)
    forces: list[tuple[float, str, float]] = []
    hashes: list[tuple[float, int]] = []
    counter = mcounter = k = 0
    end = time.monotonic() + args.duration
    while not stop["now"] and time.monotonic() < end:
        tx.send(*encode(x, C, counter))
        counter = (counter + 1) % 16
        if k % 10 == 0:
            tx.send(*encode(MassFrame(973.0, 114.0), C, mcounter))
            mcounter = (mcounter + 1) % 16
        k += 1
        time.sleep(0.001)
        for msg in reader.drain():
            _, _, v = decode(msg.arbitration_id, bytes(msg.data))
            if isinstance(v, ForceCommand):
                forces.append((msg.timestamp, v.mode.name, v.force))
            elif isinstance(v, CtrlInfo) and (not hashes or hashes[-1][1] != v.gains_hash):
                hashes.append((msg.timestamp, v.gains_hash))
    bus.shutdown()
    return {"forces": forces, "hashes": hashes}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=("observe", "inject", "steady"))
    ap.add_argument("--group", required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--state", default="0.01,0.0,0.0,0.0", help="steady: x1,x2,x3,x4")
    args = ap.parse_args()
    out = {"observe": observe, "inject": inject, "steady": steady}[args.role](args)
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
