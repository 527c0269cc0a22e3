"""The compiled layouts (can_db.layout) against cantools, the DBC's authority.

For every message of qcar.dbc: random values over each signal's whole range, the
range corners, values just inside and outside cantools' tolerance, and random
payloads for decoding. The E2E bytes (counter, CRC) are compared too.
"""

from __future__ import annotations

import math
from dataclasses import fields

import pytest
from cantools.database.errors import EncodeError
from hypothesis import given, settings
from hypothesis import strategies as st

from can_db import Corner, Kind, SignalRangeError, database, decode, encode
from can_db.crc import e2e_crc
from can_db.database import data_id_list
from can_db.frames import FRAME_TYPES, decode_values, encode_values
from can_db.layout import RANGE_SLACK, LayoutError, layout

MESSAGES = [m for m in database().messages]
IDS = [m.frame_id for m in MESSAGES]


def names(fid: int) -> tuple[str, ...]:
    return tuple(f.name for f in fields(FRAME_TYPES[Kind(fid & ~0xF)]))


def value_strategy(sig: object) -> st.SearchStrategy[float | int]:
    """A physical value the signal can carry: a raw integer in range, times the scale, or the range ends."""
    lo_raw = -(1 << (sig.length - 1)) if sig.is_signed else 0  # type: ignore[attr-defined]
    hi_raw = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1  # type: ignore[attr-defined]
    scale = sig.scale  # type: ignore[attr-defined]
    if scale == 1:
        return st.integers(lo_raw, hi_raw)
    on_grid = st.integers(lo_raw, hi_raw).map(lambda r: r * scale)
    anywhere = st.floats(sig.minimum, sig.maximum, allow_nan=False)  # type: ignore[attr-defined]
    return st.one_of(on_grid, anywhere, st.sampled_from([sig.minimum, sig.maximum, 0.0]))  # type: ignore[attr-defined]


def cantools_encode(fid: int, values: dict[str, float | int], counter: int) -> bytes:
    msg = database().get_message_by_frame_id(fid)
    raw = bytearray(msg.encode({"crc": 0, "counter": counter, **values}, scaling=True, padding=False, strict=True))
    raw[0] = e2e_crc(raw, data_id_list(fid)[counter])
    return bytes(raw)


def test_every_message_compiles_and_its_range_is_its_raw_range() -> None:
    for m in MESSAGES:
        lay = layout(m.frame_id, names(m.frame_id))
        assert lay.length == m.length and lay.data_ids == data_id_list(m.frame_id)
        for f in lay.fields:
            sig = m.get_signal_by_name(f.name)
            lo_raw = -(1 << (f.bits - 1)) if f.signed else 0
            hi_raw = (1 << (f.bits - 1)) - 1 if f.signed else (1 << f.bits) - 1
            # the DBC range is exactly what the bits can carry: a value in range always fits
            assert math.isclose(sig.minimum, lo_raw * f.scale) and math.isclose(sig.maximum, hi_raw * f.scale)


def test_a_wrong_field_list_is_refused_where_the_layout_is_built() -> None:
    fid = Kind.STATE.frame_id(Corner.FL)
    with pytest.raises(LayoutError, match="STATE_FL"):
        layout(fid, ("x1", "x2", "x3"))


@pytest.mark.parametrize("fid", IDS, ids=[m.name for m in MESSAGES])
@settings(max_examples=150, deadline=None)
@given(data=st.data(), counter=st.integers(0, 15))
def test_encode_equals_cantools(fid: int, data: st.DataObject, counter: int) -> None:
    msg = database().get_message_by_frame_id(fid)
    values = {n: data.draw(value_strategy(msg.get_signal_by_name(n)), label=n) for n in names(fid)}
    cls = FRAME_TYPES[Kind(fid & ~0xF)]
    typed = {f.name: (int(values[f.name]) if str(f.type) in ("bool", "Mode", "int") else values[f.name])
             for f in fields(cls)}
    if "mode" in typed and typed["mode"] > 4:
        typed["mode"] = typed["mode"] % 5  # Mode has 5 values; the codec below is tested on the raw field
    values.update({k: typed[k] for k in ("mode",) if k in typed})
    got_id, got = encode(cls(**typed), Corner(fid & 0xF), counter)
    assert got_id == fid
    assert got == cantools_encode(fid, values, counter)
    # the hot path's codec (values in field order, no frame object): the same bytes, and back
    assert encode_values(fid, tuple(typed[n] for n in names(fid)), counter) == got
    assert decode_values(fid, got) == [getattr(decode(fid, got)[2], n) for n in names(fid)]


@pytest.mark.parametrize("fid", IDS, ids=[m.name for m in MESSAGES])
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_unpack_equals_cantools_on_any_payload(fid: int, data: st.DataObject) -> None:
    msg = database().get_message_by_frame_id(fid)
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    want = msg.decode(payload, decode_choices=False, scaling=True)
    lay = layout(fid, names(fid))
    got = dict(zip(names(fid), lay.unpack(payload), strict=True))
    for n, v in got.items():
        assert v == want[n] and type(v) is type(want[n]), n  # bit-equal floats, ints stay ints


@pytest.mark.parametrize("fid", IDS, ids=[m.name for m in MESSAGES])
def test_decode_round_trips_the_typed_frame(fid: int) -> None:
    msg = database().get_message_by_frame_id(fid)
    cls = FRAME_TYPES[Kind(fid & ~0xF)]
    vals = {}
    for f in fields(cls):
        sig = msg.get_signal_by_name(f.name)
        vals[f.name] = {"bool": True, "Mode": 3, "int": int(sig.maximum)}.get(str(f.type), sig.minimum)
    frame = cls(**vals)
    fid2, payload = encode(frame, Corner(fid & 0xF), 9)
    corner, counter, back = decode(fid2, payload)
    assert (corner, counter, back) == (Corner(fid & 0xF), 9, frame)
    ref = msg.decode(payload, decode_choices=False, scaling=True)
    assert ref["counter"] == 9 and ref["crc"] == payload[0]


@pytest.mark.parametrize("fid", IDS, ids=[m.name for m in MESSAGES])
def test_range_edges_follow_cantools_tolerance(fid: int) -> None:
    """Just inside cantools' slack encodes in both; just outside fails in both."""
    msg = database().get_message_by_frame_id(fid)
    cls = FRAME_TYPES[Kind(fid & ~0xF)]
    base = {f.name: (0 if str(f.type) != "float" else 0.0) for f in fields(cls)}
    for f in fields(cls):
        if str(f.type) != "float":
            continue
        sig = msg.get_signal_by_name(f.name)
        slack = abs(sig.scale) * RANGE_SLACK
        for edge, sign in ((sig.minimum, -1), (sig.maximum, 1)):
            inside, outside = edge + sign * slack * 0.5, edge + sign * slack * 2
            ok = encode(cls(**{**base, f.name: inside}), Corner(fid & 0xF), 0)[1]
            assert ok == cantools_encode(fid, {**base, f.name: inside}, 0)
            with pytest.raises(SignalRangeError, match=f"{msg.name}.{f.name}"):
                encode(cls(**{**base, f.name: outside}), Corner(fid & 0xF), 0)
            with pytest.raises(EncodeError):
                cantools_encode(fid, {**base, f.name: outside}, 0)
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(SignalRangeError, match="not finite"):
                encode(cls(**{**base, f.name: bad}), Corner(fid & 0xF), 0)


def test_rounding_is_half_to_even_like_cantools() -> None:
    fid = Kind.FORCE_CMD.frame_id(Corner.FL)
    cls = FRAME_TYPES[Kind.FORCE_CMD]
    for force in (0.125, 0.375, -0.125, 8191.625, -8191.875):  # exact halves of the 0.25 N step
        got = encode(cls(force, 1, 3), Corner.FL, 0)[1]
        assert got == cantools_encode(fid, {"force": force, "mode": 1, "state_counter": 3, "saturated": 0,
                                            "premise_clamped": 0, "delay_exceeded": 0, "stale": 0, "fallback": 0,
                                            "premise_mismatch": 0}, 0)
