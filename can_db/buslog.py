"""Bus logs: every frame to a file that candump, cantools and python-can read.

The format follows the file's suffix, through python-can's :class:`can.Logger`: ``.log``
is candump ``-L`` (``(1734280000.123456) vcan0 101#0A1B... R``), ``.asc``, ``.blf``,
``.csv``, ``.trc`` and ``.mf4`` are the others. ``cantools decode can_db/qcar.dbc <
bus.log`` and ``cantools plot`` read the ``.log`` form; ``can.LogReader`` reads them all
(``qcar-replay`` does).

:class:`BusLog` is what a real-time loop uses (``qcar-ctrl`` / ``qcar-plant --log-bus``):
the loop only appends a frame to a bounded queue, a helper thread writes the queue
out every :data:`FLUSH_S`. A full queue drops the newest frames and counts them; it
never blocks the loop. Timestamps are wall-clock seconds (the kernel's receive stamp
for a received frame, ``time.time()`` when a frame is sent), as candump writes them.

The bench's listener, a process of its own on the bus that logs every frame it sees,
is :mod:`hil.buslisten`.
"""

from __future__ import annotations

import collections
import re
import threading
import time
from pathlib import Path

import can

from qcar_rt.lean import mf4_backend

#: How often the writer thread empties the queue (s).
FLUSH_S = 0.05
#: Frames the queue holds: 16 s of the bench's traffic at ~4 frames per ms.
CAPACITY = 1 << 16


def log_channel_name(iface: str | None) -> str:
    """The channel name a log carries: the interface's (``vcan0``) where it is one, else ``can0`` (a
    multicast group's dotted address is no interface name)."""
    return iface if iface and re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,14}", iface) else "can0"


class BusLogError(ValueError):
    """A log file that cannot be written or read (one line naming the file)."""


def open_writer(path: str | Path) -> can.io.generic.MessageWriter:
    """python-can's writer for ``path``'s suffix; :class:`BusLogError` names the file on failure."""
    if Path(path).suffix.lower() == ".mf4":
        mf4_backend()
    try:
        return can.Logger(str(path))
    except (ImportError, NotImplementedError):  # python-can's MF4 writer without asammdf
        raise BusLogError(f"{path}: an MF4 bus log needs asammdf: pip install 'qcar[mdf]'") from None
    except (ValueError, OSError) as exc:
        raise BusLogError(f"{path}: cannot write a bus log there: {exc}") from None


class BusLog:
    """A bounded, non-blocking bus log for a real-time loop (see the module docstring)."""

    def __init__(self, path: str | Path, channel: str = "can0", capacity: int = CAPACITY) -> None:
        self.path, self.channel, self.capacity = Path(path), channel, capacity
        self._writer = open_writer(path)
        #: messages, or (stamp, id, payload, fd, is_rx) that the writer thread makes into messages
        self._q: collections.deque[can.Message | tuple[float, int, bytes, bool, bool]] = collections.deque()
        self.dropped = 0
        self.written = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bus-log", daemon=True)
        self._thread.start()

    def rx(self, msg: can.Message) -> None:
        """Log a received frame (its own timestamp). Real-time: an append, or a count when full."""
        if len(self._q) >= self.capacity:
            self.dropped += 1
            return
        self._q.append(msg)

    def rx_frame(self, frame_id: int, payload: bytes, stamp: float, fd: bool = False) -> None:
        """:meth:`rx` of a frame read as (id, payload, stamp) (``BusReader.drain_frames``); the message is built
        by the writer thread. Real-time: as :meth:`rx`."""
        if len(self._q) >= self.capacity:
            self.dropped += 1
            return
        self._q.append((stamp, frame_id, payload, fd, True))

    def tx(self, frame_id: int, payload: bytes, fd: bool = False) -> None:
        """Log a frame this process sends, stamped now. Real-time: as :meth:`rx`."""
        if len(self._q) >= self.capacity:
            self.dropped += 1
            return
        self._q.append((time.time(), frame_id, payload, fd, False))

    def _drain(self) -> None:
        q, w = self._q, self._writer
        while q:
            msg = q.popleft()
            if type(msg) is tuple:
                stamp, fid, payload, fd, is_rx = msg
                msg = can.Message(timestamp=stamp, arbitration_id=fid, data=payload, is_extended_id=False,
                                  is_fd=fd, bitrate_switch=fd, is_rx=is_rx, channel=self.channel)
            assert isinstance(msg, can.Message)
            if msg.channel is None or not isinstance(msg.channel, str) or msg.channel != self.channel:
                msg.channel = self.channel  # one name for the whole log, whatever each backend reports
            w.on_message_received(msg)
            self.written += 1

    def _run(self) -> None:
        while not self._stop.wait(FLUSH_S):
            self._drain()

    def close(self) -> int:
        """Write what is queued, close the file; the number of frames dropped."""
        self._stop.set()
        self._thread.join(timeout=10)
        self._drain()
        self._writer.stop()
        return self.dropped


def read_log(path: str | Path) -> list[can.Message]:
    """Every frame of a bus log (any format python-can reads), in time order."""
    p = Path(path)
    if not p.is_file():
        raise BusLogError(f"{path}: no such file")
    if p.suffix.lower() == ".mf4":
        mf4_backend()
    try:
        msgs = [m for m in can.LogReader(str(p)) if not (m.is_error_frame or m.is_remote_frame)]
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        raise BusLogError(f"{path}: not a bus log python-can reads: {exc}") from None
    if not msgs:
        raise BusLogError(f"{path}: no frames")
    msgs.sort(key=lambda m: m.timestamp)
    return msgs
