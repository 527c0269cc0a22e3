"""Opening a python-can bus, and a send path that never blocks.

:func:`open_bus` takes ``--iface`` (the channel, e.g. ``vcan0``) and ``--interface``
(python-can's interface name). Anything not given falls back to python-can's own
configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_CONFIG``, ``can.conf`` /
``~/.canrc``), then to ``socketcan``. Receive filters admit only the ids the caller
reads, so a process never sees its own frames (udp_multicast echoes them).

``udp_multicast`` sends IP multicast; it is refused unless the process is in a
network namespace whose only interface is ``lo`` (see DESIGN.md, Testing).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from collections.abc import Iterable
from typing import Any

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
        cfg.setdefault("fd", False)
    filters: list[Any] = [
        {"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in sorted(set(receive_ids))
    ]
    cfg.setdefault("receive_own_messages", False)
    try:
        return can.Bus(can_filters=filters, **cfg)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
        where = f"CAN interface '{cfg['interface']}' channel '{cfg['channel']}'"
        raise BusConfigError(f"cannot open {where}: {exc}") from None


def drain(bus: can.BusABC, limit: int = 1024) -> list[can.Message]:
    """Every frame waiting on ``bus`` that passes its filters, without blocking.

    ``bus.recv(timeout=0)`` cannot be used for this: on backends that filter in
    software (udp_multicast, virtual) it returns None as soon as it reads one
    filtered-out frame (e.g. our own multicast echo), leaving wanted frames queued
    until the next cycle. So this reads the backend directly and applies the filters
    itself (python-can 4.x ``_recv_internal`` / ``_matches_filters``).
    """
    out: list[can.Message] = []
    for _ in range(limit):
        msg, already_filtered = bus._recv_internal(timeout=0.0)
        if msg is None:
            break
        if already_filtered or bus._matches_filters(msg):
            out.append(msg)
    return out


def make_message(frame_id: int, payload: bytes) -> can.Message:
    """A classic, 11-bit python-can message."""
    return can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False, is_fd=False)


class LatestSender:
    """Non-blocking sends: on a full queue keep only the newest frame per id and count drops.

    ``send`` never waits (``timeout=0``). A frame that cannot go out now is kept as
    pending for its id; a newer frame of the same id replaces it (the older one is a
    drop). Pending frames go out first on the next ``send`` or ``flush``.
    """

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self._pending: dict[int, can.Message] = {}
        self.sent = 0
        self.drops = 0
        self.deferred = 0

    def _try(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=0)
        except can.CanError:
            return False
        self.sent += 1
        return True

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
        if self._pending:
            if frame_id in self._pending:
                del self._pending[frame_id]
                self.drops += 1
            self.flush()
        msg = make_message(frame_id, payload)
        if not self._pending and self._try(msg):
            return True
        self._pending[frame_id] = msg
        self.deferred += 1
        return False

    @property
    def pending(self) -> int:
        return len(self._pending)
