"""Bit layouts of the qcar messages, compiled once from ``qcar.dbc`` for the hot path.

cantools is the authority on the DBC: it parses the file, and tools and tests use it.
Per frame, though, cantools builds dicts, looks signals up by name and range-checks
through several layers (~20 us per encode here). The loops only need a handful of
shifts: :func:`layout` turns each message into a :class:`Layout` (one
:class:`Field` per signal, in the typed frame's field order) when it is first used,
and :meth:`Layout.pack` / :meth:`Layout.unpack` do the integer packing in code generated
once per message.

They reproduce cantools exactly (``tests/test_layout_codec.py`` checks every signal
over its whole range, the corners and the E2E bytes against ``Message.encode`` /
``decode``):

* a physical value v becomes ``round(v / scale)`` (Python's round: half to even);
* ``strict`` range check with cantools' tolerance: v may pass the DBC minimum or
  maximum by at most ``|scale| * 1e-6``;
* decoding gives ``raw * scale`` for scaled signals and the integer for scale 1.

Only little-endian integer signals with offset 0 occur in ``qcar.dbc``; compiling any
other signal raises :class:`LayoutError`, so a DBC edit that needs more is caught
where the layout is built, not on the bus.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from typing import Any, NamedTuple

from can_db.database import data_id_list, database

#: cantools' slack on the DBC range (strict encode): |scale| * this beyond min/max still encodes.
RANGE_SLACK = 1e-6
#: Signals every message carries that the frame classes do not (filled by the E2E layer).
E2E_SIGNALS = ("crc", "counter")


class LayoutError(ValueError):
    """A DBC signal the compiled layouts cannot represent."""


class Field(NamedTuple):
    """One signal: where it sits, how it scales, what range it accepts."""

    name: str
    start: int
    bits: int
    signed: bool
    scale: float | int
    integer: bool  # scale 1: the value is the raw integer
    low: float  # lowest accepted physical value (DBC minimum minus the slack)
    high: float


class Layout:
    """A message's payload length, E2E Profile 2 DataIDList and signal fields (the frame's order).

    Attributes
    ----------
    pack : callable ``(values, counter) -> bytearray``
        Payload for ``values`` (one per field, in order) with the alive counter; the
        CRC byte 0 is left 0. Raises ``ValueError`` naming the message and signal if a
        value is outside its range or not finite (callers turn it into their own type).
    unpack : callable ``(payload) -> list``
        Physical values of the fields, in order, of a payload of the right length.
    source : str
        The generated Python of both: straight-line code, one line per signal with
        the constants inlined (no loop, no attribute or dict lookup per frame).
    """

    __slots__ = ("data_ids", "fields", "length", "name", "pack", "source", "unpack")

    def __init__(self, name: str, length: int, data_ids: tuple[int, ...], fields: tuple[Field, ...]) -> None:
        self.name, self.length, self.data_ids, self.fields = name, length, data_ids, fields
        self.source = _generate(length, fields)
        scope: dict[str, Any] = {"_range_error": self._range_error}
        exec(compile(self.source, f"<layout {name}>", "exec"), scope)  # our own generated code (see _generate)
        self.pack: Callable[[tuple[float | int, ...], int], bytearray] = scope["pack"]
        self.unpack: Callable[[bytes | bytearray], list[float | int]] = scope["unpack"]

    def _range_error(self, values: tuple[float | int, ...]) -> ValueError:
        for f, v in zip(self.fields, values, strict=True):
            if not (f.low <= v <= f.high):
                return ValueError(f"{self.name}.{f.name}: value {v} is outside [{f.low:g}, {f.high:g}]")
        return ValueError(f"{self.name}: no value out of range")  # not reached: pack found one


def _generate(length: int, fields: tuple[Field, ...]) -> str:
    """Source of ``pack(values, counter)`` and ``unpack(payload)`` for these fields (repr keeps floats exact)."""
    names = [f"v{i}" for i in range(len(fields))]
    pack = ["def pack(values, counter):", f"    {', '.join(names)}, = values", "    acc = (counter & 0x0F) << 8"]
    unpack = ["def unpack(payload):", "    acc = int.from_bytes(payload, 'little')"]
    for v, f in zip(names, fields, strict=True):
        mask = (1 << f.bits) - 1
        raw = f"round({v})" if f.integer else f"round({v} / {f.scale!r})"
        pack += [f"    if not ({f.low!r} <= {v} <= {f.high!r}):  # {f.name}; False for NaN too",
                 "        raise _range_error(values)",
                 f"    acc |= ({raw} & {mask:#x}) << {f.start}"]
        unpack.append(f"    {v} = (acc >> {f.start}) & {mask:#x}  # {f.name}")
        if f.signed:
            unpack.append(f"    if {v} >> {f.bits - 1}: {v} -= {1 << f.bits:#x}")
        if not f.integer:
            unpack.append(f"    {v} = {v} * {f.scale!r}")
    pack.append(f"    return bytearray(acc.to_bytes({length}, 'little'))")
    unpack.append(f"    return [{', '.join(names)}]")
    return "\n".join([*pack, "", *unpack]) + "\n"


def _field(msg_name: str, sig: object) -> Field:
    from cantools.database.can import Signal

    assert isinstance(sig, Signal)
    where = f"{msg_name}.{sig.name}"
    if sig.byte_order != "little_endian" or sig.is_float or sig.offset != 0:
        raise LayoutError(f"{where}: only little-endian integer signals with offset 0 are compiled")
    if sig.minimum is None or sig.maximum is None:
        raise LayoutError(f"{where}: the DBC gives no range")
    scale = sig.scale
    integer = scale == 1
    slack = abs(scale) * RANGE_SLACK
    return Field(sig.name, sig.start, sig.length, sig.is_signed, int(scale) if integer else float(scale), integer,
                 sig.minimum - slack, sig.maximum + slack)


@cache
def layout(frame_id: int, order: tuple[str, ...]) -> Layout:
    """The compiled layout of ``frame_id`` with its fields in ``order`` (the typed frame's field names).

    Raises
    ------
    KeyError
        If the id is not in ``qcar.dbc``.
    LayoutError
        If ``order`` does not name exactly the message's signals apart from crc and
        counter, or a signal is of a kind the layouts do not compile.
    """
    msg = database().get_message_by_frame_id(frame_id)
    sigs = {s.name: s for s in msg.signals}
    for name, start, bits in (("crc", 0, 8), ("counter", 8, 4)):
        s = sigs.get(name)
        if s is None or (s.start, s.length) != (start, bits):
            raise LayoutError(f"{msg.name}.{name}: expected at bit {start}, {bits} bits (E2E layout)")
    rest = set(sigs) - set(E2E_SIGNALS)
    if set(order) != rest or len(order) != len(rest):
        raise LayoutError(f"{msg.name}: frame fields {sorted(order)} differ from the DBC signals {sorted(rest)}")
    return Layout(msg.name, msg.length, data_id_list(frame_id),
                  tuple(_field(msg.name, sigs[n]) for n in order))
