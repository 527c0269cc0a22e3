"""Typed frames in SI units and their encoding (layouts compiled from the DBC).

Frame building is kept apart from socket I/O: :func:`encode` returns the frame id and
payload bytes with the E2E counter and CRC filled in; :func:`decode` turns a payload
that already passed the E2E check (:mod:`can_db.e2e`) back into a typed frame.
Values outside a signal's range raise :class:`SignalRangeError`; nothing is clamped
silently (callers that want a bounded counter do it explicitly, e.g. :func:`wrap_count`).

The controller's cycle uses :func:`encode_values` / :func:`decode_values`: the same
layouts and bytes, with the fields' values in field order instead of a frame object.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from operator import attrgetter
from typing import Any, ClassVar, NamedTuple, Union

from can_db.crc import e2e_crc
from can_db.database import Corner, Kind, Mode
from can_db.layout import Layout, layout

COUNTER_MODULO = 16


class SignalRangeError(ValueError):
    """A value cannot be represented in its signal (out of range or not finite)."""


def wrap_count(n: int, bits: int) -> int:
    """Event counter in an unsigned field of ``bits`` bits, wrapping (mod 2**bits): it never sticks at the top.

    A receiver takes the difference of two readings mod 2**bits; at CTRL_STATUS's
    10 Hz that is exact as long as fewer than 2**bits events happen in 100 ms.
    """
    return int(n) % (1 << bits)


@dataclass(frozen=True, slots=True)
class StateFrame:
    """Suspension state x (eq. 2): x1 = zs - zu, x2 = zu - zr (m); x3 = zs', x4 = zu' (m/s)."""

    KIND: ClassVar[Kind] = Kind.STATE
    x1: float
    x2: float
    x3: float
    x4: float


@dataclass(frozen=True, slots=True)
class MassFrame:
    """Premise variables: sprung mass ``ms`` and unsprung mass ``mu`` (kg)."""

    KIND: ClassVar[Kind] = Kind.MASS
    ms: float
    mu: float


@dataclass(frozen=True, slots=True)
class ForceCommand:
    """Force command u (N), the controller mode and the counter of the state it answers."""

    KIND: ClassVar[Kind] = Kind.FORCE_CMD
    force: float
    mode: Mode
    state_counter: int
    saturated: bool = False
    premise_clamped: bool = False
    delay_exceeded: bool = False
    stale: bool = False
    fallback: bool = False  # masses stale: the fallback gain acts
    premise_mismatch: bool = False  # the memberships moved more over dbar than the certified delta


@dataclass(frozen=True, slots=True)
class CtrlStatus:
    """Controller heartbeat; counters wrap (see :func:`wrap_count`)."""

    KIND: ClassVar[Kind] = Kind.CTRL_STATUS
    mode: Mode
    transitions: int
    overruns: int
    rejected: int
    premise_clamps: int
    premise_mismatches: int = 0


@dataclass(frozen=True, slots=True)
class CtrlInfo:
    """Gains file identity (first 32 bits of its sha256), latency p99 (s), certificate re-checked and holding."""

    KIND: ClassVar[Kind] = Kind.CTRL_INFO
    gains_hash: int
    latency_p99: float
    certified: bool = False


@dataclass(frozen=True, slots=True)
class CtrlHealth:
    """Actuator health as the controller estimates it from the state frames (``controller.health``)."""

    KIND: ClassVar[Kind] = Kind.CTRL_HEALTH
    m_a: float  # estimated actuator effectiveness, [0, 1.2]
    confidence: float  # [0, 1]
    degraded: bool = False
    excited: bool = False  # the last state updated the fit (False: the estimate is held)
    member: int = 15  # bank member acting; 15: the safe member or no bank
    bank: bool = False
    supervisor: bool = False  # the supervisor holds the safe member
    switches: int = 0  # wraps mod 256
    vehicle: bool = False  # the vehicle law acts (controller.core, a vehicle gains file)
    cross_stale: bool = False  # a vehicle law is loaded but another corner or its controller is not current


@dataclass(frozen=True, slots=True)
class PlantStatus:
    """Bench truth from the emulator: applied force (N), m_a, delay d (s), command age (s)."""

    KIND: ClassVar[Kind] = Kind.PLANT_STATUS
    applied_force: float
    fault_gain: float
    delay: float
    cmd_age: float
    cmd_timeout: bool = False


Frame = Union[StateFrame, MassFrame, ForceCommand, CtrlStatus, CtrlInfo, CtrlHealth, PlantStatus]

FRAME_TYPES: dict[Kind, type[Any]] = {
    t.KIND: t for t in (StateFrame, MassFrame, ForceCommand, CtrlStatus, CtrlInfo, CtrlHealth, PlantStatus)
}


class _Codec(NamedTuple):
    """Everything :func:`encode` / :func:`decode` need for one frame id, built on first use."""

    layout: Layout
    pack: Callable[[tuple[Any, ...], int], bytearray]  # layout.pack, looked up once
    unpack: Callable[[bytes | bytearray], list[Any]]
    corner: Corner
    cls: type[Any]
    names: tuple[str, ...]
    values: Callable[[Any], tuple[Any, ...]]  # the frame's field values in layout order
    wraps: tuple[tuple[int, Callable[[Any], Any]], ...]  # fields decoded as bool / Mode, not the number


#: Fields decoded as something other than the number on the wire.
_WRAP: dict[str, Callable[[Any], Any]] = {"bool": bool, "Mode": Mode}
_CODECS: dict[int, _Codec] = {}


def _codec(frame_id: int) -> _Codec:
    c = _CODECS.get(frame_id)
    if c is None:
        kind, corner = Kind(frame_id & ~0xF), Corner(frame_id & 0xF)
        cls = FRAME_TYPES[kind]
        names = tuple(f.name for f in fields(cls))
        getter = attrgetter(*names) if len(names) > 1 else (lambda f, n=names[0]: (getattr(f, n),))
        wraps = tuple((i, _WRAP[str(f.type)]) for i, f in enumerate(fields(cls)) if str(f.type) in _WRAP)
        lay = layout(frame_id, names)
        c = _CODECS[frame_id] = _Codec(lay, lay.pack, lay.unpack, corner, cls, names, getter, wraps)
    return c


def warm(frame_ids: Iterable[int]) -> None:
    """Compile the layouts of ``frame_ids`` now (a few ms each), not in a real-time loop's first cycle."""
    for fid in frame_ids:
        if fid not in _CODECS:
            _codec(fid)


def encode(frame: Frame, corner: Corner, counter: int) -> tuple[int, bytes]:
    """Frame id and payload of ``frame`` for ``corner`` with alive counter ``counter``.

    Packs with the layout compiled from the DBC (:mod:`can_db.layout`), equal to
    cantools' strict ``Message.encode`` byte for byte.

    Raises
    ------
    SignalRangeError
        If a value is not finite or outside its signal's range (names frame and signal).
    """
    frame_id = frame.KIND + corner
    c = _CODECS.get(frame_id) or _codec(frame_id)
    return frame_id, _pack(c, c.values(frame), counter)


def encode_values(frame_id: int, values: tuple[Any, ...], counter: int) -> bytes:
    """:func:`encode` for the hot path: the payload of ``frame_id`` from its fields' values in field order.

    The same bytes as ``encode(Type(*values), ...)`` without building the frame object
    (a frozen dataclass costs about 1.5 us to build here, a tenth of a control cycle's work).
    """
    c = _CODECS.get(frame_id) or _codec(frame_id)
    return _pack(c, values, counter)


def _pack(c: _Codec, values: tuple[Any, ...], counter: int) -> bytes:
    try:
        raw = c.pack(values, counter)
    except ValueError as exc:
        for name, v in zip(c.names, values, strict=True):
            if isinstance(v, float) and not math.isfinite(v):
                raise SignalRangeError(f"{c.layout.name}.{name}: value {v} is not finite") from None
        raise SignalRangeError(str(exc)) from None
    raw[0] = e2e_crc(raw, c.layout.data_ids[counter & 0x0F])
    return bytes(raw)


def decode(frame_id: int, payload: bytes | bytearray) -> tuple[Corner, int, Frame]:
    """(corner, alive counter, typed frame) of a payload that passed the E2E check.

    Raises
    ------
    ValueError
        If the payload's length is not the message's, or a mode field holds a value
        that is no :class:`Mode`.
    """
    c = _CODECS.get(frame_id) or _codec(frame_id)
    return c.corner, payload[1] & 0x0F, c.cls(*decode_values(frame_id, payload))


def decode_values(frame_id: int, payload: bytes | bytearray) -> list[Any]:
    """:func:`decode` for the hot path: the frame's field values in field order, no frame object.

    Raises
    ------
    ValueError
        As :func:`decode`.
    """
    c = _CODECS.get(frame_id) or _codec(frame_id)
    if len(payload) != c.layout.length:
        raise ValueError(f"{c.layout.name}: {len(payload)} bytes, the DBC says {c.layout.length}")
    values: list[Any] = c.unpack(payload)
    for i, wrap in c.wraps:
        values[i] = wrap(values[i])
    return values
