"""Tier 3: a real SocketCAN vcan0 (run inside the VM of issue #7; skips where the kernel has no CAN)."""

from __future__ import annotations

import os
import socket

import pytest

from can_db import Corner, E2EReceiver, E2EStatus, Kind, StateFrame, encode
from can_db.bus import LatestSender, open_bus

IFACE = os.environ.get("QCAR_VCAN", "vcan0")
SID = Kind.STATE.frame_id(Corner.FL)


def vcan_reason() -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"kernel has no CAN sockets: {exc}"
    try:
        s.bind((IFACE,))
    except OSError as exc:
        return f"no {IFACE}: {exc}"
    finally:
        s.close()
    return None


# QCAR_REQUIRE_VCAN=1 (set by tests/vm/inside.sh): fail instead of skipping when vcan0 is missing
_SKIP = vcan_reason() is not None and os.environ.get("QCAR_REQUIRE_VCAN") != "1"
pytestmark = [pytest.mark.socketcan, pytest.mark.skipif(_SKIP, reason=str(vcan_reason()))]


def test_state_frames_cross_a_real_vcan() -> None:
    plant = open_bus(IFACE, "socketcan", [Kind.FORCE_CMD.frame_id(Corner.FL)])
    ctrl = open_bus(IFACE, "socketcan", [SID])
    try:
        tx = LatestSender(plant)
        rx = E2EReceiver([SID], t0=0.0)
        for k in range(20):
            assert tx.send(*encode(StateFrame(0.001 * k, 0, 0, 0), Corner.FL, k))
        got = [ctrl.recv(timeout=2.0) for _ in range(20)]
        assert all(m is not None for m in got)
        status = [rx.check(m.arbitration_id, bytes(m.data), 0.001 * i).status for i, m in enumerate(got) if m]
        assert status == [E2EStatus.OK] * 20
        assert plant.recv(timeout=0.05) is None  # no own frames
    finally:
        plant.shutdown()
        ctrl.shutdown()
