"""Typed encode/decode: round trip within half an LSB over every signal's range; typed range errors."""

from __future__ import annotations

import math
from dataclasses import astuple, fields

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_db import (
    Corner,
    CtrlInfo,
    CtrlStatus,
    ForceCommand,
    MassFrame,
    Mode,
    PlantStatus,
    SignalRangeError,
    StateFrame,
    decode,
    encode,
)
from can_db.database import message
from can_db.frames import FRAME_TYPES, Frame


def signal_range(cls: type, name: str) -> tuple[float, float, float]:
    sig = message(cls.KIND.frame_id(Corner.FL)).get_signal_by_name(name)
    return float(sig.minimum), float(sig.maximum), float(sig.scale)


def in_range(cls: type, name: str) -> st.SearchStrategy[float]:
    lo, hi, _ = signal_range(cls, name)
    return st.floats(lo, hi, allow_nan=False)


def frames() -> st.SearchStrategy[Frame]:
    strategies = []
    for cls in FRAME_TYPES.values():
        kwargs: dict[str, st.SearchStrategy[object]] = {}
        for f in fields(cls):
            if f.type == "float":
                kwargs[f.name] = in_range(cls, f.name)
            elif f.type == "bool":
                kwargs[f.name] = st.booleans()
            elif f.type == "Mode":
                kwargs[f.name] = st.sampled_from(list(Mode))
            else:
                lo, hi, _ = signal_range(cls, f.name)
                kwargs[f.name] = st.integers(int(lo), int(hi))
        strategies.append(st.builds(cls, **kwargs))
    return st.one_of(strategies)


@settings(max_examples=400)
@given(frames(), st.sampled_from(list(Corner)), st.integers(0, 1000))
def test_round_trip_within_half_lsb(frame: Frame, corner: Corner, counter: int) -> None:
    fid, payload = encode(frame, corner, counter)
    got_corner, got_counter, back = decode(fid, payload)
    assert got_corner is corner and got_counter == counter % 16
    assert type(back) is type(frame)
    for f, a, b in zip(fields(frame), astuple(frame), astuple(back), strict=True):
        if f.type == "float":
            _, _, lsb = signal_range(type(frame), f.name)
            assert abs(a - b) <= lsb / 2 * (1 + 1e-9), (f.name, a, b)
        else:
            assert a == b, f.name


@pytest.mark.parametrize(
    "frame",
    [
        StateFrame(0.2, 0, 0, 0),
        StateFrame(0, 0, -3.0, 0),
        StateFrame(0, 0, 0, math.nan),
        MassFrame(-1.0, 100.0),
        ForceCommand(1e5, Mode.ACTIVE, 0),
        ForceCommand(math.inf, Mode.ACTIVE, 0),
        CtrlStatus(Mode.ACTIVE, 0, 70000, 0, 0),
        CtrlInfo(2**32, 0.0),
        PlantStatus(0.0, 1.5, 0.0, 0.0),
    ],
)
def test_out_of_range_is_a_typed_error_naming_the_signal(frame: Frame) -> None:
    with pytest.raises(SignalRangeError) as exc:
        encode(frame, Corner.FL, 0)
    msg = str(exc.value)
    assert msg.startswith(message(frame.KIND.frame_id(Corner.FL)).name)
