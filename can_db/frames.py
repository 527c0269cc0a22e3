"""Typed frames in SI units and their encoding around cantools.

Frame building is kept apart from socket I/O: :func:`encode` returns the frame id and
payload bytes with the E2E counter and CRC filled in; :func:`decode` turns a payload
that already passed the E2E check (:mod:`can_db.e2e`) back into a typed frame.
Values outside a signal's range raise :class:`SignalRangeError`; nothing is clamped
silently (callers that want a bounded counter do it explicitly, e.g. :func:`wrap_count`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Union, cast

from cantools.database.errors import EncodeError

from can_db.crc import e2e_crc
from can_db.database import Corner, Kind, Mode, data_id, message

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


@dataclass(frozen=True, slots=True)
class CtrlStatus:
    """Controller heartbeat; counters wrap (see :func:`wrap_count`)."""

    KIND: ClassVar[Kind] = Kind.CTRL_STATUS
    mode: Mode
    transitions: int
    overruns: int
    rejected: int
    premise_clamps: int


@dataclass(frozen=True, slots=True)
class CtrlInfo:
    """Gains file identity (first 32 bits of its sha256), latency p99 (s), certificate re-checked and holding."""

    KIND: ClassVar[Kind] = Kind.CTRL_INFO
    gains_hash: int
    latency_p99: float
    certified: bool = False


@dataclass(frozen=True, slots=True)
class PlantStatus:
    """Bench truth from the emulator: applied force (N), m_a, delay d (s), command age (s)."""

    KIND: ClassVar[Kind] = Kind.PLANT_STATUS
    applied_force: float
    fault_gain: float
    delay: float
    cmd_age: float
    cmd_timeout: bool = False


Frame = Union[StateFrame, MassFrame, ForceCommand, CtrlStatus, CtrlInfo, PlantStatus]

FRAME_TYPES: dict[Kind, type[Any]] = {
    t.KIND: t for t in (StateFrame, MassFrame, ForceCommand, CtrlStatus, CtrlInfo, PlantStatus)
}


def _converters(cls: type[Any]) -> tuple[tuple[str, Callable[[Any], Any]], ...]:
    conv: dict[str, Callable[[Any], Any]] = {"float": float, "int": int, "bool": bool, "Mode": Mode}
    return tuple((f.name, conv[str(f.type)]) for f in fields(cls))


_CONVERT = {kind: _converters(cls) for kind, cls in FRAME_TYPES.items()}


def encode(frame: Frame, corner: Corner, counter: int) -> tuple[int, bytes]:
    """Frame id and payload of ``frame`` for ``corner`` with alive counter ``counter``.

    Raises
    ------
    SignalRangeError
        If a value is not finite or outside its signal's range (names frame and signal).
    """
    kind = frame.KIND
    frame_id = kind.frame_id(corner)
    msg = message(frame_id)
    signals: dict[str, float | int] = {"crc": 0, "counter": counter % COUNTER_MODULO}
    for name, _ in _CONVERT[kind]:  # the fields are scalars: getattr, not astuple's deep copy (hot path)
        value = getattr(frame, name)
        v = int(value) if isinstance(value, (bool, Mode)) else value
        if isinstance(v, float) and not math.isfinite(v):
            raise SignalRangeError(f"{msg.name}.{name}: value {v} is not finite")
        signals[name] = v
    try:
        raw = bytearray(msg.encode(signals, scaling=True, padding=False, strict=True))
    except EncodeError as exc:
        raise SignalRangeError(f"{msg.name}: {exc}") from None
    raw[0] = e2e_crc(raw, data_id(frame_id))
    return frame_id, bytes(raw)


def decode(frame_id: int, payload: bytes) -> tuple[Corner, int, Frame]:
    """(corner, alive counter, typed frame) of a payload that passed the E2E check."""
    kind, corner = Kind(frame_id & ~0xF), Corner(frame_id & 0xF)
    sig = cast(dict[str, Any], message(frame_id).decode(payload, decode_choices=False, scaling=True))
    values = [conv(sig[name]) for name, conv in _CONVERT[kind]]
    return corner, int(sig["counter"]), FRAME_TYPES[kind](*values)
