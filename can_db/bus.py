"""Opening a python-can bus, and a send path that never blocks.

:func:`open_bus` takes ``--iface`` (the channel, e.g. ``vcan0``) and ``--interface``
(python-can's interface name). Anything not given falls back to python-can's own
configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_CONFIG``, ``can.conf`` /
``~/.canrc``), then to ``socketcan``. Receive filters admit only the ids the caller
reads, so a process never sees its own frames (udp_multicast echoes them).

``udp_multicast`` sends IP multicast; it is refused unless the process is in a
network namespace whose only interface is ``lo`` (docs/architecture.md, Test tiers).

Framing. The quarter car's contract is classic CAN. The four-corner bus carries the
same payloads and ids as CAN FD frames with bit-rate switching (``docs/full-vehicle.md``:
the bus budget). A reader and a sender are made for one framing (``fd``); a frame of the
other framing is dropped and counted (:class:`DropKind`), and the first one is named in
one line (:meth:`BusReader.read_frames`), so a peer on the other framing is told why it
hears nothing rather than left to time out.
"""

from __future__ import annotations

import enum
import logging
import os
import select
import shutil
import socket
import struct
import subprocess
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

import can

DEFAULT_INTERFACE = "socketcan"
#: IPv4 group for the tier-2 multicast bus (IPv6 does not route on a lo-only namespace).
DEFAULT_MULTICAST_GROUP = "239.74.163.1"


class BusConfigError(RuntimeError):
    """The bus could not be configured or opened (message names the interface/channel)."""


class UnsafeNetworkError(BusConfigError):
    """udp_multicast was asked for outside a private, loopback-only network namespace."""


def network_interfaces() -> list[str]:
    """Names of the network interfaces of this process's network namespace."""
    return [name for _, name in socket.if_nameindex()]


def only_lo() -> bool:
    """Whether ``lo`` is the only interface of this network namespace (where multicast is allowed)."""
    return network_interfaces() == ["lo"]


def private_ns_possible() -> bool:
    """Whether this process can make a private namespace (root, ``unshare`` and ``ip`` present)."""
    return os.geteuid() == 0 and shutil.which("unshare") is not None and shutil.which("ip") is not None


def setup_lo() -> None:
    """In a fresh ``unshare -n`` namespace: ``lo`` up, multicast on, and 224.0.0.0/4 routed to it."""
    require_private_netns()
    for argv in (["link", "set", "lo", "up"], ["link", "set", "lo", "multicast", "on"],
                 ["route", "add", "224.0.0.0/4", "dev", "lo"]):
        subprocess.run(["ip", *argv], check=True, capture_output=True)


def require_private_netns() -> None:
    """Raise :class:`UnsafeNetworkError` unless ``lo`` is the only interface here."""
    names = network_interfaces()
    if names != ["lo"]:
        raise UnsafeNetworkError(
            "udp_multicast refused: this network namespace has interfaces "
            f"{', '.join(names)}; run inside a private namespace with only 'lo' (unshare -n / ip netns)"
        )


def _configured_interface() -> str | None:
    """The interface python-can's own config sources name (rc, env, CAN_CONFIG, files), if any."""
    for source in (can.rc, can.util.load_environment_config(), can.util.load_file_config()):
        value = source.get("interface") or source.get("bustype")
        if value:
            return str(value)
    return None


def bus_config(iface: str | None, interface: str | None, **extra: Any) -> dict[str, Any]:
    """Resolved python-can configuration: explicit arguments, then python-can's config, then defaults."""
    given = {k: v for k, v in (("interface", interface), ("channel", iface)) if v}
    given.update(extra)
    if "interface" not in given and not _configured_interface():
        given["interface"] = DEFAULT_INTERFACE
    try:
        cfg = dict(can.util.load_config(config=given))
    except (can.CanInterfaceNotImplementedError, ValueError) as exc:
        raise BusConfigError(f"CAN configuration: {exc}") from None
    if cfg["interface"] == "udp_multicast" and not cfg.get("channel"):
        cfg["channel"] = DEFAULT_MULTICAST_GROUP
    if not cfg.get("channel"):
        raise BusConfigError(f"no CAN channel given for interface '{cfg['interface']}' (use --iface)")
    return cfg


def open_bus(iface: str | None, interface: str | None, receive_ids: Iterable[int], **extra: Any) -> can.BusABC:
    """Open a bus that delivers only ``receive_ids`` (11-bit, exact match).

    Raises
    ------
    BusConfigError
        Unknown interface, missing channel, or the backend failed to open.
    UnsafeNetworkError
        udp_multicast outside a private loopback-only namespace.
    """
    cfg = bus_config(iface, interface, **extra)
    if cfg["interface"] == "udp_multicast":
        require_private_netns()
    if cfg["interface"] in ("udp_multicast", "socketcan"):
        # receive FD frames as frames, so a classic BusReader drops, counts and names them (a classic-only
        # socket would hide them: udp_multicast returns None, the kernel drops them); and the four-corner
        # bus sends them
        cfg.setdefault("fd", True)
    filters: list[Any] = [
        {"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in sorted(set(receive_ids))
    ]
    cfg.setdefault("receive_own_messages", False)
    try:
        bus = can.Bus(can_filters=filters, **cfg)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
        where = f"CAN interface '{cfg['interface']}' channel '{cfg['channel']}'"
        raise BusConfigError(f"cannot open {where}: {exc}") from None
    if cfg["interface"] == "udp_multicast":
        _grow_rcvbuf(bus)
        _attach_id_filter(bus, sorted(set(receive_ids)))
    return bus


#: Most ids a kernel-side filter is built for (beyond it, e.g. a listener of every id, the bus filters in Python).
KERNEL_FILTER_IDS_MAX = 64
_SO_ATTACH_FILTER = 26  # linux/asm-generic/socket.h
#: Where python-can's udp_multicast datagram (a msgpack map) holds what the kernel filter looks at: the map's first
#: key 'timestamp' (fixstr of 9) at 1, the second key 'arbitration_id' (fixstr of 14) at 20 after the float64
#: stamp, and its value at 35 (uint16, 0xcd, big-endian at 36 for our 11-bit ids >= 0x80).
_MSGPACK_LAYOUT = ((1, 0xA9), (20, 0xAE), (35, 0xCD))
_MSGPACK_ID_AT = 36
_UDP_HEADER = 8  # a UDP socket's filter sees the datagram from its UDP header on


def id_filter_program(ids: list[int]) -> list[tuple[int, int, int, int]]:
    """Classic BPF (code, jt, jf, k) that passes a udp_multicast datagram whose frame id is in ``ids``.

    A datagram not laid out as python-can packs it (another version, another peer) passes,
    so the Python filter behind still decides: the kernel only drops what it can read.
    """
    ld_b, ld_h, jeq, ret = 0x30, 0x28, 0x15, 0x06
    out: list[tuple[int, int, int, int]] = []
    tail = 1 + len(ids) + 2  # the id load, one test per id, drop, pass
    for i, (offset, value) in enumerate(_MSGPACK_LAYOUT):
        out.append((ld_b, 0, 0, _UDP_HEADER + offset))
        after = (len(_MSGPACK_LAYOUT) - i - 1) * 2 + tail  # instructions after this test
        out.append((jeq, 0, after - 1, value))  # not the layout: jump to the last one, pass
    out.append((ld_h, 0, 0, _UDP_HEADER + _MSGPACK_ID_AT))
    for j, fid in enumerate(ids):
        out.append((jeq, len(ids) - j, 0, fid))  # a wanted id: jump over the rest and the drop, to pass
    out += [(ret, 0, 0, 0), (ret, 0, 0, 0xFFFFFFFF)]
    return out


def _attach_id_filter(bus: can.BusABC, ids: list[int]) -> bool:
    """Filter the udp_multicast socket in the kernel, as SocketCAN's can_filters do: a peer then wakes only for
    its own frames (four controllers at 1 kHz each woke for every frame of the car: 18 % of a CPU each at 500 Hz).
    Best effort: False (and the Python filter alone) where it cannot be attached."""
    import ctypes

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is None or not ids or len(ids) > KERNEL_FILTER_IDS_MAX:
        return False
    prog = id_filter_program(ids)
    code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *ins) for ins in prog))
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, struct.pack("HL", len(prog), ctypes.addressof(code)))
    except OSError:
        return False
    return True


def _grow_rcvbuf(bus: can.BusABC) -> None:
    """A deeper receive queue for the datagram bus, so a burst or a stall does not lose frames in the kernel."""
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is None:
        return
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, RCVBUF_BYTES)
            return
        except OSError:
            continue


#: Most frames one :meth:`BusReader.drain` reads (one cycle's budget); the rest wait a cycle, counted.
DRAIN_BUDGET = 512
#: Receive buffer asked for on datagram backends (the kernel caps it at net.core.rmem_max unless root).
RCVBUF_BYTES = 4 << 20


class DropKind(enum.Enum):
    """Why the transport dropped a frame before it reached the E2E check."""

    MALFORMED = "malformed"  # the backend could not decode it (e.g. a datagram with dlc != len(data))
    FD = "fd"  # a CAN FD frame on this classic-CAN contract
    CLASSIC = "classic"  # a classic frame on a CAN FD bus (the four-corner framing)
    ERROR_FRAME = "error_frame"  # a bus error frame (SocketCAN delivers them unless filtered)
    REMOTE_FRAME = "remote_frame"  # an RTR frame: no data to act on


class BusReadError(RuntimeError):
    """The bus itself failed while draining (e.g. link down); frames read before it are kept."""


def _bus_failure(exc: BaseException) -> bool:
    """A receive error of the bus itself (an OS error), as opposed to one undecodable frame."""
    return isinstance(exc, OSError) or isinstance(exc.__cause__, OSError)


class _UdpSource:
    """udp_multicast read straight from python-can's socket: one non-blocking ``recvmsg`` a datagram.

    python-can's own ``recv`` costs a ``select`` per datagram and wraps every undecodable
    one in a chained exception (about 10 us a datagram here); this keeps the same
    decoding (``unpack_message`` with ``check=True``) and the kernel's receive stamp
    (SO_TIMESTAMPNS, set up by python-can) at about a third of that, so a flood of
    garbage cannot outrun the drain.
    """

    def __init__(self, mc: Any, ids: frozenset[int] | None = None, fd: bool = False) -> None:
        import msgpack
        from can.interfaces.udp_multicast.utils import unpack_message

        self.sock: socket.socket = mc._socket
        self.size: int = mc.max_buffer
        self.anc: int = mc.received_ancillary_buffer_size if mc.timestamp_nanosecond else 0
        self.unpack = unpack_message
        self.unpackb = msgpack.unpackb
        self.pending: can.Message | None = None
        #: the ids the bus's filters admit exactly (None: filters the fast path cannot apply, or none at all)
        self.ids = ids
        self.fd = fd
        self.lengths = _FD_LENGTHS if fd else _CLASSIC_LENGTHS

    def _datagram(self) -> tuple[bytes, float] | None:
        try:
            data, anc, _, _ = self.sock.recvmsg(self.size, self.anc, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return None
        if anc:
            sec, nsec = _TIMESPEC.unpack_from(anc[0][2])
            return data, sec + nsec * 1e-9
        return data, 0.0  # no kernel stamp: the reader's own read time is used (RxClock fallback)

    def _message(self, data: bytes, stamp: float) -> can.Message:
        if not data or not (0x80 <= data[0] <= 0x8F or data[0] in (0xDE, 0xDF)):
            return MALFORMED  # python-can packs a message as a msgpack map: this is not one
        msg: can.Message = self.unpack(data, replace={"timestamp": stamp}, check=True)
        return msg

    def recv(self) -> tuple[can.Message | None, bool]:
        got = self._datagram()
        if got is None:
            return None, False
        return self._message(*got), False

    def recv_frame(self) -> tuple[tuple[int, bytes, float] | can.Message | None, bool]:
        """:meth:`recv` for the hot path: a wanted data frame of this reader's framing as (id, payload, stamp).

        The fast path reads the msgpack map's fields and builds no ``can.Message``. It takes only what
        python-can's checked ``unpack_message`` would take unchanged (every flag as this reader
        expects, the id one the filters admit, the length the framing allows and the dlc says);
        anything else goes the checked way (a ``can.Message``, or MALFORMED), so the counting stays
        the reader's. True second: the frame passed the filters.
        """
        got = self._datagram()
        if got is None:
            return None, False
        data, stamp = got
        ids = self.ids
        if ids is not None and data and data[0] == _MSGPACK_MAP11:
            try:
                m = self.unpackb(data)
                fid, payload = m["arbitration_id"], m["data"]
                if (fid in ids and type(payload) is bytes and m["dlc"] == len(payload) and len(payload) in self.lengths
                        and m["is_fd"] is self.fd and m["bitrate_switch"] is self.fd and m["is_extended_id"] is False
                        and m["is_error_frame"] is False and m["is_remote_frame"] is False
                        and m["error_state_indicator"] is False and m.keys() == _MSG_KEYS):
                    return (fid, payload, stamp), True
            except Exception:  # whatever msgpack makes of it, the checked path decides
                pass
        return self._message(data, stamp), False

    def empty(self) -> bool:
        return True  # recv() only returns None when the socket is empty


_TIMESPEC = struct.Struct("@ll")
#: A msgpack map of 11 entries: python-can's udp_multicast datagram (pack_message), the fast path's only form.
_MSGPACK_MAP11 = 0x8B
#: Its keys: python-can's checked path refuses any other (``can.Message`` takes them as arguments).
_MSG_KEYS = frozenset(("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                       "dlc", "data", "is_fd", "bitrate_switch", "error_state_indicator"))
_CLASSIC_LENGTHS = frozenset(range(9))
_FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
#: Returned by a source for a datagram it could not decode (cheaper than raising per datagram).
MALFORMED = can.Message()


def exact_ids(bus: can.BusABC) -> frozenset[int] | None:
    """The 11-bit ids a bus's filters admit, when they are exact-match filters on standard ids; else None."""
    filters = getattr(bus, "filters", None)
    if not filters:
        return None
    ids = set()
    for f in filters:
        if f.get("can_mask") != 0x7FF or f.get("extended") is not False:
            return None
        ids.add(f["can_id"])
    return frozenset(ids)


def _udp_source(bus: can.BusABC, fd: bool = False) -> _UdpSource | None:
    mc = getattr(bus, "_multicast", None)
    if type(bus).__name__ != "UdpMulticastBus" or not hasattr(mc, "_socket"):
        return None
    return _UdpSource(mc, exact_ids(bus), fd)


class BusReader:
    """Reads every frame waiting on a bus without blocking; bad frames are dropped one at a time.

    Each call of :meth:`drain` empties the socket up to ``budget`` frames (a cycle that
    hits the budget is counted in ``budget_hits``; the rest is read next cycle). A frame
    that cannot be decoded, a CAN FD frame, an error frame and a remote frame are each
    dropped alone and counted in ``drops`` by :class:`DropKind`; the frames around them
    are kept. Frames of ids outside the bus filters are skipped (``filtered``).

    ``bus.recv(timeout=0)`` is not used: on backends that filter in software
    (udp_multicast, virtual) it returns None as soon as it reads one filtered-out frame,
    leaving wanted frames queued. So this reads the backend directly and applies the
    filters itself (python-can 4.x ``_recv_internal`` / ``_matches_filters``).
    """

    def __init__(self, bus: can.BusABC, budget: int = DRAIN_BUDGET, fd: bool = False) -> None:
        self.bus = bus
        self.budget = budget
        self.fd = fd  # the framing this reader takes: CAN FD frames (True) or classic ones
        #: the first frame of the other framing (its id and whether it was FD), until read_frames says it
        self.wrong_framing: tuple[int, bool] | None = None
        self._framing_said = False
        self.drops = dict.fromkeys(DropKind, 0)
        self.filtered = 0
        self.read = 0
        self.budget_hits = 0
        self.errors = 0  # drains that failed (the bus itself, not one frame)
        self.failing = False  # latched at a failed drain, released when frames are read again
        try:
            fno = bus.fileno()
        except (NotImplementedError, AttributeError, OSError, ValueError):
            fno = -1
        self._fileno: int | None = fno if isinstance(fno, int) and fno >= 0 else None  # python-can: -1 for none
        udp = _udp_source(bus, fd)
        self._recv: Callable[[], tuple[can.Message | None, bool]] = (
            udp.recv if udp is not None else lambda: bus._recv_internal(timeout=0.0))
        #: the hot path's read: a wanted frame as (id, payload, stamp) where the backend can (udp_multicast)
        self._recv_frame: Callable[[], tuple[tuple[int, bytes, float] | can.Message | None, bool]] = (
            udp.recv_frame if udp is not None else self._recv)
        self._empty: Callable[[], bool] = udp.empty if udp is not None else lambda: not self._waiting()

    def dropped(self) -> int:
        """All frames dropped by the transport so far."""
        return sum(self.drops.values())

    @property
    def can_wait(self) -> bool:
        """Whether :meth:`wait` can block on the bus (the backend has a file descriptor)."""
        return self._fileno is not None

    def wait(self, timeout_s: float) -> bool:
        """Block until a frame is waiting or ``timeout_s`` has passed; True if one is waiting.

        Without a file descriptor (:attr:`can_wait` False) it returns False at once.
        """
        if self._fileno is None:
            return False
        try:
            return bool(select.select([self._fileno], [], [], max(timeout_s, 0.0))[0])
        except (OSError, ValueError):
            return False

    def wait_frame(self, timeout_s: float) -> bool:
        """:meth:`wait`, but False at once while the bus is failing: a failed socket may stay readable, and a
        loop that waits on it would spin."""
        return not self.failing and self.wait(timeout_s)

    def _waiting(self) -> bool:
        if self._fileno is None:
            return False
        try:
            return bool(select.select([self._fileno], [], [], 0.0)[0])
        except (OSError, ValueError):
            return False

    def drain(self) -> list[can.Message]:
        """The wanted frames waiting now, oldest first.

        Raises
        ------
        BusReadError
            The bus failed (e.g. the link went down); the frames read before the failure
            are in its ``frames`` attribute.
        """
        return self._drain(False)

    def drain_frames(self) -> list[tuple[int, bytes, float]]:
        """:meth:`drain` for the hot path: each wanted frame as (id, payload, receive stamp), oldest first.

        The same frames, counts and errors as :meth:`drain`; on udp_multicast no ``can.Message`` is
        built for a well-formed wanted frame (``_UdpSource.recv_frame``).
        """
        return self._drain(True)

    def _drain(self, frames: bool) -> list[Any]:
        out: list[Any] = []
        drops = self.drops
        recv = self._recv_frame if frames else self._recv
        for _ in range(self.budget):
            try:
                msg, already_filtered = recv()
            except (can.CanError, OSError, ValueError, TypeError) as exc:
                if _bus_failure(exc):
                    err = BusReadError(str(exc))
                    err.frames = out  # type: ignore[attr-defined]
                    raise err from exc
                drops[DropKind.MALFORMED] += 1
                continue
            if isinstance(msg, tuple):  # the fast path's: wanted, of this framing, filtered
                self.read += 1
                out.append(msg)
                continue
            if msg is MALFORMED:
                drops[DropKind.MALFORMED] += 1
                continue
            if msg is None:
                # a backend may swallow a frame and return None (udp_multicast: an FD frame on a classic
                # bus; open_bus avoids that with fd=True): read on while the socket still has data
                if self._empty():
                    return out
                continue
            if self._admit(msg, already_filtered):
                out.append((msg.arbitration_id, bytes(msg.data), msg.timestamp) if frames else msg)
        self.budget_hits += 1
        return out

    def _admit(self, msg: can.Message, already_filtered: bool) -> bool:
        """Whether a read message is a wanted data frame of this framing; what is not is counted by why."""
        drops = self.drops
        if msg.is_error_frame:
            drops[DropKind.ERROR_FRAME] += 1
        elif msg.is_remote_frame:
            drops[DropKind.REMOTE_FRAME] += 1
        elif msg.is_fd != self.fd:
            drops[DropKind.FD if msg.is_fd else DropKind.CLASSIC] += 1
            if self.wrong_framing is None:
                self.wrong_framing = (msg.arbitration_id, msg.is_fd)
        elif already_filtered or self.bus._matches_filters(msg):
            self.read += 1
            return True
        else:
            self.filtered += 1
        return False

    def read_frames(self, raw: bool = False) -> tuple[list[Any], tuple[int, str] | None]:
        """:meth:`drain` for a loop that must run on: a failed bus is counted and latched, never raised.

        ``raw``: the frames as :meth:`drain_frames` gives them, (id, payload, stamp), not messages.

        Returns the frames read and, only when the bus begins failing or recovers, or the
        first frame of the other framing arrives, one (``logging`` level, line) for the caller
        to log (once per spell, not per cycle). While :attr:`failing`, the socket may stay
        readable: callers must not spin on it.
        """
        try:
            msgs = self._drain(raw)
        except BusReadError as exc:
            self.errors += 1
            kept: list[can.Message] = getattr(exc, "frames", [])
            if self.failing:
                return kept, None
            self.failing = True
            return kept, (logging.WARNING, f"bus receive error: {exc} (counting, running on)")
        if self.failing and msgs:
            self.failing = False
            return msgs, (logging.INFO, "bus receive recovered")
        if self.wrong_framing is not None and not self._framing_said:
            self._framing_said = True
            return msgs, (logging.ERROR, framing_error(*self.wrong_framing, self.fd))
        return msgs, None

    def counts(self) -> dict[str, int]:
        """Transport counters by name (for summaries)."""
        return {"read": self.read, "filtered": self.filtered, "budget_hits": self.budget_hits, "errors": self.errors,
                **{k.value: n for k, n in self.drops.items()}}


def framing_error(frame_id: int, was_fd: bool, fd: bool) -> str:
    """The one line for a peer that hears the other framing: which frame, how it came, what this peer runs."""
    from can_db.database import split_frame_id

    known = split_frame_id(frame_id)
    name = f"{known[0].name}_{known[1].name}" if known else "a frame"
    came, runs = ("CAN FD", "classic CAN (the quarter car)") if was_fd else ("classic CAN", "CAN FD (four corners)")
    hint = "start this peer with --can-fd" if was_fd else "start this peer without --can-fd"
    return (f"{name} (0x{frame_id:03X}) arrived as {came}, but this peer runs {runs}: its frames are dropped; "
            f"the bus's peers must use one framing ({hint})")


def make_message(frame_id: int, payload: bytes, fd: bool = False) -> can.Message:
    """An 11-bit python-can message: classic, or CAN FD with bit-rate switching."""
    return can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False, is_fd=fd, bitrate_switch=fd)


class _UdpWriter:
    """udp_multicast sends straight to python-can's socket: one non-blocking ``sendto`` a frame.

    The datagram is python-can's own wire format (``pack_message``: a msgpack map of the
    message's fields), built from a per-id map kept between frames, so no
    ``can.Message`` is built and no socket option changes per send (python-can's
    ``send(timeout=0)`` does both: about 10 us a frame here, on the plant's critical path).
    """

    def __init__(self, mc: Any, fd: bool = False) -> None:
        import msgpack

        self.fd = fd
        self.sock: socket.socket = mc._socket
        self.dest: Any = mc._send_destination
        self.packb = msgpack.packb
        self._maps: dict[int, dict[str, Any]] = {}

    def pack(self, frame_id: int, payload: bytes) -> bytes:
        """The datagram of one frame of this writer's framing (python-can's ``pack_message`` of it)."""
        m = self._maps.get(frame_id)
        if m is None:
            m = self._maps[frame_id] = {
                "timestamp": 0.0, "arbitration_id": frame_id, "is_extended_id": False, "is_remote_frame": False,
                "is_error_frame": False, "channel": None, "dlc": 0, "data": b"", "is_fd": self.fd,
                "bitrate_switch": self.fd, "error_state_indicator": False}
        m["dlc"] = len(payload)
        m["data"] = payload
        data: bytes = self.packb(m, use_bin_type=True)
        return data

    def write(self, data: bytes) -> bool:
        """Send one datagram now; False if the socket would block. Raises ``can.CanOperationError``."""
        try:
            return bool(self.sock.sendto(data, socket.MSG_DONTWAIT, self.dest) == len(data))
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as exc:
            raise can.CanOperationError(f"failed to send via socket: {exc}") from exc


def _udp_writer(bus: can.BusABC, fd: bool = False) -> _UdpWriter | None:
    mc = getattr(bus, "_multicast", None)
    if type(bus).__name__ != "UdpMulticastBus" or not hasattr(mc, "_socket") or not hasattr(mc, "_send_destination"):
        return None
    return _UdpWriter(mc, fd)


class Prepared(NamedTuple):
    """A frame built for sending (:meth:`LatestSender.prepare`): its id, payload and what goes on the wire."""

    frame_id: int
    payload: bytes
    wire: Any  # the udp_multicast datagram, or a can.Message for other buses


class LatestSender:
    """Non-blocking sends: on a full queue keep only the newest frame per id and count drops.

    ``send`` never waits (``timeout=0``). A frame that cannot go out now is kept as
    pending for its id; a newer frame of the same id replaces it (the older one is a
    drop). Pending frames go out first on the next ``send`` or ``flush``.

    Building a frame is separate from its I/O: :meth:`prepare` builds what goes on the
    wire ahead (a real-time caller, in its slack), :meth:`send_prepared` only writes it.
    On udp_multicast both skip python-can's ``send`` (:class:`_UdpWriter`).
    """

    def __init__(self, bus: can.BusABC, fd: bool = False) -> None:
        self.bus = bus
        self.fd = fd  # send CAN FD frames with bit-rate switching (the four-corner bus), else classic
        self._pending: dict[int, Prepared] = {}
        self.sent = 0
        self.drops = 0
        self.deferred = 0
        self._udp = _udp_writer(bus, fd)

    def prepare(self, frame_id: int, payload: bytes) -> Prepared:
        """What :meth:`send_prepared` puts on the wire for this frame."""
        udp = self._udp
        return Prepared(frame_id, payload, udp.pack(frame_id, payload) if udp is not None
                        else make_message(frame_id, payload, self.fd))

    def _try(self, p: Prepared) -> bool:
        try:
            if self._udp is not None:
                ok = self._udp.write(p.wire)
            else:
                self.bus.send(p.wire, timeout=0)
                ok = True
        except can.CanError:
            return False
        if ok:
            self.sent += 1
        return ok

    def flush(self) -> int:
        """Try pending frames once; returns how many are still pending."""
        for fid in sorted(self._pending):
            if self._try(self._pending[fid]):
                del self._pending[fid]
            else:
                break
        return len(self._pending)

    def send(self, frame_id: int, payload: bytes) -> bool:
        """Send now if possible; otherwise keep as the pending frame of its id. True if sent."""
        return self.send_prepared(self.prepare(frame_id, payload))

    def send_prepared(self, p: Prepared) -> bool:
        """:meth:`send` of a frame :meth:`prepare` built. True if sent."""
        if self._pending:
            if p.frame_id in self._pending:
                del self._pending[p.frame_id]
                self.drops += 1
            self.flush()
        if not self._pending and self._try(p):
            return True
        self._pending[p.frame_id] = p
        self.deferred += 1
        return False

    @property
    def pending(self) -> int:
        return len(self._pending)
