"""Bus opening (python-can config layering), receive filters, the multicast guard, non-blocking sends."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import can
import pytest
from can.interfaces.virtual import VirtualBus

from can_db import Corner, Kind, StateFrame, encode
from can_db.bus import (
    BusConfigError,
    LatestSender,
    UnsafeNetworkError,
    bus_config,
    open_bus,
    require_private_netns,
)

SID = Kind.STATE.frame_id(Corner.FL)
FID = Kind.FORCE_CMD.frame_id(Corner.FL)


@pytest.fixture(autouse=True)
def clean_can_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG", "CAN_BITRATE"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc of the machine


def test_explicit_arguments_win(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    cfg = bus_config("vcan3", "socketcan")
    assert cfg["interface"] == "socketcan" and cfg["channel"] == "vcan3"


def test_environment_is_honoured(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    cfg = bus_config(None, None)
    assert cfg["interface"] == "virtual" and cfg["channel"] == "from-env"


def test_can_config_json_is_honoured(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_CONFIG", '{"interface": "virtual", "channel": "json-ch", "bitrate": 500000}')
    cfg = bus_config(None, None)
    assert cfg["interface"] == "virtual" and cfg["channel"] == "json-ch" and cfg["bitrate"] == 500000


def test_canrc_file_is_honoured(tmp_path: Path) -> None:
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = rc-ch\n")
    cfg = bus_config(None, None)
    assert cfg["interface"] == "virtual" and cfg["channel"] == "rc-ch"


def test_default_interface_is_socketcan() -> None:
    assert bus_config("vcan0", None)["interface"] == "socketcan"


def test_missing_channel_is_a_clear_error() -> None:
    with pytest.raises(BusConfigError, match="--iface"):
        bus_config(None, None)


def test_unknown_interface_is_a_clear_error() -> None:
    with pytest.raises(BusConfigError, match="nosuchbus"):
        open_bus("x", "nosuchbus", [SID])


def test_filters_deliver_only_subscribed_ids_and_never_own_frames() -> None:
    plant = open_bus("t-filters", "virtual", [FID])
    ctrl = open_bus("t-filters", "virtual", [SID])
    try:
        sid, data = encode(StateFrame(0.01, 0, 0, 0), Corner.FL, 1)
        plant.send(can.Message(arbitration_id=sid, data=data, is_extended_id=False))
        plant.send(can.Message(arbitration_id=0x7FF, data=b"\0", is_extended_id=False))
        got = ctrl.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == SID and bytes(got.data) == data
        assert ctrl.recv(timeout=0.05) is None  # 0x7FF filtered
        assert plant.recv(timeout=0.05) is None  # its own frame is not echoed
    finally:
        plant.shutdown()
        ctrl.shutdown()


def test_multicast_refused_outside_private_namespace(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(socket, "if_nameindex", lambda: [(1, "lo"), (2, "eth0")])
    with pytest.raises(UnsafeNetworkError, match="eth0"):
        require_private_netns()
    with pytest.raises(UnsafeNetworkError):
        open_bus("239.74.163.1", "udp_multicast", [SID])
    monkeypatch.setattr(socket, "if_nameindex", lambda: [(1, "lo")])
    require_private_netns()


class FullQueueBus(VirtualBus):
    """A virtual bus whose transmit queue can be made 'full' (send raises like socketcan's ENOBUFS)."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.full = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        assert timeout == 0, "sends must never block"
        if self.full:
            raise can.CanOperationError("Transmit buffer full")
        super().send(msg, timeout)


def test_latest_sender_keeps_newest_per_id_and_counts_drops() -> None:
    bus = FullQueueBus(channel="t-full")
    peer = VirtualBus(channel="t-full")
    try:
        tx = LatestSender(bus)
        assert tx.send(FID, b"\x01" * 5)
        bus.full = True
        assert not tx.send(FID, b"\x02" * 5)
        assert not tx.send(FID, b"\x03" * 5)  # replaces \x02: one drop
        assert not tx.send(SID, b"\x04" * 8)  # another id waits beside it
        assert tx.drops == 1 and tx.pending == 2
        bus.full = False
        assert tx.flush() == 0
        got = [bytes(m.data) for m in iter(lambda: peer.recv(timeout=0.05), None)]
        assert got == [b"\x01" * 5, b"\x03" * 5, b"\x04" * 8]
        assert tx.sent == 3
    finally:
        bus.shutdown()
        peer.shutdown()
