"""CRC-8H2F against its published check value and two independent implementations."""

from __future__ import annotations

import crccheck  # type: ignore[import-untyped]
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given
from hypothesis import strategies as st

from can_db.crc import crc8_h2f, e2e_crc


def test_published_check_values() -> None:
    # AUTOSAR SWS CRC Library, CRC-8H2F: check value of "123456789" and listed samples.
    assert crc8_h2f(b"123456789") == 0xDF
    assert crc8_h2f(bytes([0x00, 0x00, 0x00, 0x00])) == 0x12
    assert crc8_h2f(bytes([0xF2, 0x01, 0x83])) == 0xC2
    assert crc8_h2f(bytes([0x0F, 0xAA, 0x00, 0x55])) == 0xC6
    assert crc8_h2f(bytes([0x00, 0xFF, 0x55, 0x11])) == 0x77
    assert crc8_h2f(bytes([0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF])) == 0x11
    assert crc8_h2f(bytes([0x92, 0x6B, 0x55])) == 0x33
    assert crc8_h2f(bytes([0xFF, 0xFF, 0xFF, 0xFF])) == 0x6C


@given(st.binary(min_size=0, max_size=16))
def test_matches_crccheck(data: bytes) -> None:
    assert crc8_h2f(data) == crccheck.crc.Crc8Autosar().calc(data)


@given(st.binary(min_size=2, max_size=8), st.integers(0, 255))
def test_e2e_crc_matches_cantools_profile2(payload: bytes, data_id: int) -> None:
    assert e2e_crc(payload, data_id) == compute_profile2_crc(payload, data_id)
