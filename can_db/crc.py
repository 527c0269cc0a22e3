"""CRC-8H2F (AUTOSAR) and the E2E checksum: plain functions, no state.

CRC-8H2F: polynomial 0x2F, initial value 0xFF, final XOR 0xFF, no reflection
(AUTOSAR SWS CRC Library). Published check value: CRC("123456789") = 0xDF.

The E2E checksum is AUTOSAR E2E Profile 2's: byte 0 carries the CRC, the low nibble
of byte 1 the alive counter, and the CRC runs over data bytes 1..n-1 followed by one
data id, the message's DataIDList entry for that counter (:func:`e2e_crc` takes the
entry; :mod:`can_db.frames` and :mod:`can_db.e2e` pick it). A frame copied onto
another id, or replayed with another counter, fails.
"""

from __future__ import annotations

POLY_H2F = 0x2F


def _table(poly: int) -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out.append(crc)
    return tuple(out)


_TABLE_H2F = _table(POLY_H2F)


def crc8_h2f(data: bytes | bytearray | memoryview, start: int = 0xFF) -> int:
    """CRC-8H2F of ``data`` (init ``start``, final XOR 0xFF); ``crc8_h2f(b"123456789") == 0xDF``."""
    crc = start
    table = _TABLE_H2F
    for b in data:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def e2e_crc(payload: bytes | bytearray, data_id: int) -> int:
    """E2E Profile 2 CRC of a frame: CRC-8H2F over ``payload[1:]`` then ``data_id`` (byte 0 is the CRC slot).

    ``data_id`` is the DataIDList entry of the frame's counter (``payload[1] & 0x0F``).
    """
    crc = 0xFF
    table = _TABLE_H2F
    for b in payload[1:]:  # a copy of at most 63 bytes: faster here than iterating a memoryview
        crc = table[crc ^ b]
    return table[crc ^ (data_id & 0xFF)] ^ 0xFF
