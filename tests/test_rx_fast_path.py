"""The hot path's receive (``BusReader.drain_frames``) against the checked one (``BusReader.drain``).

On udp_multicast, ``drain_frames`` reads a well-formed wanted datagram's msgpack fields itself
and builds no ``can.Message``; everything else goes python-can's checked ``unpack_message``.
Here both readers get the same random datagrams, valid frames of every kind and framing and
corrupted ones, and must give the same frames (id, payload bytes, stamp) and the same counts.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from can_db import Corner, Kind
from can_db.bus import BusReader
from can_db.buslog import BusLog

WANTED = [k.frame_id(c) for k in (Kind.STATE, Kind.FORCE_CMD) for c in Corner]
FD_LENGTHS = [*range(9), 12, 16, 20, 24, 32, 48, 64]


class UdpMulticastBus(can.BusABC):  # the class name BusReader recognises: a socket pair stands for the group
    def __init__(self, sock: socket.socket, ids: list[int]) -> None:
        self._multicast = SimpleNamespace(_socket=sock, max_buffer=4096, received_ancillary_buffer_size=0,
                                          timestamp_nanosecond=False)
        self._sock = sock
        super().__init__(channel="test", can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False}
                                                      for i in ids])

    def __del__(self) -> None:
        self.shutdown()

    def fileno(self) -> int:
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise AssertionError("BusReader reads the socket itself")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise AssertionError("not sent through")


def reader(fd: bool) -> tuple[BusReader, socket.socket]:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    return BusReader(UdpMulticastBus(b, WANTED), fd=fd), a


def datagram(rng: random.Random) -> bytes:
    """A python-can datagram of a random frame (wanted or not, either framing, any flag), sometimes corrupted."""
    is_fd = rng.random() < 0.5
    fid = rng.choice(WANTED) if rng.random() < 0.7 else rng.randrange(0x800)
    kind = rng.random()
    n = rng.choice(FD_LENGTHS if is_fd else range(9))
    msg = can.Message(arbitration_id=fid, is_extended_id=False, is_fd=is_fd,
                      bitrate_switch=is_fd and rng.random() < 0.8, error_state_indicator=is_fd and rng.random() < 0.1,
                      is_remote_frame=not is_fd and kind < 0.05, is_error_frame=0.05 <= kind < 0.1,
                      data=None if (not is_fd and kind < 0.05) else bytes(rng.randrange(256) for _ in range(n)))
    raw = bytearray(pack_message(msg))
    r = rng.random()
    if r < 0.15:  # a flipped byte anywhere: a key, a type tag, a value
        raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
    elif r < 0.2:
        del raw[rng.randrange(len(raw)):]
    return bytes(raw)


def counts(r: BusReader) -> dict[str, int]:
    return {**r.counts(), "wrong_framing": int(r.wrong_framing is not None)}


@pytest.mark.parametrize("fd", [False, True])
def test_the_fast_path_gives_what_the_checked_path_gives_on_random_datagrams(fd: bool) -> None:
    rng = random.Random(20261225 + fd)
    fast, to_fast = reader(fd)
    checked, to_checked = reader(fd)
    for _ in range(300):  # batches of a few datagrams, as a cycle reads them
        batch = [datagram(rng) for _ in range(rng.randrange(1, 6))]
        for d in batch:
            to_fast.send(d)
            to_checked.send(d)
        want = [(m.arbitration_id, bytes(m.data), m.timestamp) for m in checked.drain()]
        got = fast.drain_frames()
        assert got == want
        assert all(type(p) is bytes for _, p, _ in got)
    assert counts(fast) == counts(checked)
    assert fast.read > 100 and fast.dropped() > 20 and fast.filtered > 20  # every class was exercised


def test_a_well_formed_wanted_frame_takes_the_fast_path() -> None:
    fast, to_fast = reader(True)
    msg = can.Message(arbitration_id=WANTED[0], data=bytes(range(8)), is_extended_id=False, is_fd=True,
                      bitrate_switch=True)
    src: Any = fast._recv_frame.__self__  # type: ignore[attr-defined]
    src.unpack = None  # the checked path would fail now: the frame must not need it
    to_fast.send(pack_message(msg))
    assert fast.drain_frames() == [(WANTED[0], bytes(range(8)), 0.0)]


def test_frames_logged_as_read_are_written_as_messages(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    log = BusLog(path, "can0")
    log.rx_frame(WANTED[0], bytes(range(8)), 1766620800.25, fd=True)
    log.tx(WANTED[4], bytes(8), fd=True)
    log.rx_frame(WANTED[1], b"\x01\x02", 1766620800.5)
    assert log.close() == 0
    back = list(can.LogReader(str(path)))
    assert [(m.arbitration_id, bytes(m.data), m.is_fd, m.is_rx) for m in back] == [
        (WANTED[0], bytes(range(8)), True, True), (WANTED[4], bytes(8), True, False),
        (WANTED[1], b"\x01\x02", False, True)]
    assert back[0].timestamp == pytest.approx(1766620800.25, abs=1e-6)
