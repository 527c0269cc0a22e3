"""Tier-2 peer for tests/test_plant_bus.py: a minimal controller stand-in for ``qcar-plant``.

Answers every valid STATE frame with a FORCE_CMD of a constant force that echoes the
state counter, until ``--answer-for`` seconds after the first state; then stays
silent (so the plant's command timeout can be observed). Checks every plant frame
with qcar's E2E receiver and, apart from it, with :class:`IndependentCheck` (the CRC by the
``autosar-e2e`` package with the DBC's DataIDList, the alive counter by hand), and prints
one JSON line: arrival times per kind, both checks' counts and the decoded PLANT_STATUS
frames.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from can_db import Corner, E2EReceiver, ForceCommand, Kind, Mode, PlantStatus, encode
from can_db.bus import LatestSender, open_bus
from can_db.e2e import E2EStatus
from can_db.frames import COUNTER_MODULO

C = Corner.FL
IDS = {k: k.frame_id(C) for k in (Kind.STATE, Kind.MASS, Kind.PLANT_STATUS)}


class IndependentCheck:
    """AUTOSAR E2E Profile 2 checked without qcar's E2E code: byte 0 is the CRC that ``autosar-e2e`` verifies with
    the frame's DataIDList (the DBC's, indexed by the counter), the low nibble of byte 1 the alive counter, which
    must step by exactly one from frame to frame of a kind (the plant's counters count frames sent, not ticks)."""

    def __init__(self) -> None:
        self.counts: dict[int, dict[str, int]] = {}
        self._last: dict[int, int] = {}

    def check(self, fid: int, payload: bytes) -> bool:
        from e2e import p02  # autosar-e2e, a C extension apart from qcar

        from can_db.database import data_id_list

        c = self.counts.setdefault(fid, {"crc_ok": 0, "crc_bad": 0, "counter_jumps": 0})
        if not p02.e2e_p02_check(payload, bytes(data_id_list(fid)), length=0):
            c["crc_bad"] += 1
            return False
        c["crc_ok"] += 1
        counter = payload[1] & 0x0F
        last = self._last.get(fid)
        if last is not None and counter != (last + 1) % 16:
            c["counter_jumps"] += 1
        self._last[fid] = counter
        return True


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--group", required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--force", type=float, default=400.0)
    ap.add_argument("--answer-for", type=float, default=1.5)
    ap.add_argument("--listen", type=float, default=6.0, help="give up this long after start")
    args = ap.parse_args()
    bus = open_bus(args.group, "udp_multicast", list(IDS.values()), port=args.port)
    tx = LatestSender(bus)
    rx = E2EReceiver(IDS.values(), t0=time.monotonic(), timeouts={i: 60.0 for i in IDS.values()})
    independent = IndependentCheck()
    print(json.dumps({"ready": True}), flush=True)
    arrivals: dict[str, list[float]] = {k.name: [] for k in IDS}
    status: list[dict[str, Any]] = []
    counter = 0
    first: float | None = None
    answered = 0
    end = time.monotonic() + args.listen
    last_frame = time.monotonic()
    while time.monotonic() < end:
        msg = bus.recv(timeout=0.2)
        now = time.monotonic()
        if msg is None:
            if first is not None and now - last_frame > 1.0:
                break  # the plant has finished
            continue
        last_frame = now
        got = rx.check(msg.arbitration_id, bytes(msg.data), now)
        independent.check(msg.arbitration_id, bytes(msg.data))
        kind = next(k for k, i in IDS.items() if i == msg.arbitration_id)
        arrivals[kind.name].append(now)
        if got.status is not E2EStatus.OK:
            continue
        if kind is Kind.STATE:
            first = now if first is None else first
            if now - first <= args.answer_for:
                cmd = ForceCommand(args.force, Mode.ACTIVE, got.counter or 0)
                tx.send(*encode(cmd, C, counter))
                counter = (counter + 1) % COUNTER_MODULO
                answered += 1
        elif isinstance(got.value, PlantStatus) and first is not None:
            v = got.value
            status.append({"t": now - first, "applied": v.applied_force, "m_a": v.fault_gain, "d": v.delay,
                           "age": v.cmd_age, "timeout": v.cmd_timeout})
    bus.shutdown()
    counts = {str(i): {s.value: n for s, n in rx.counts(i).items() if n} for i in IDS.values()}
    print(json.dumps({"arrivals": arrivals, "counts": counts, "status": status, "answered": answered,
                      "independent": {str(i): c for i, c in independent.counts.items()}}), flush=True)


if __name__ == "__main__":
    main()
