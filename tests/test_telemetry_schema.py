"""Telemetry rows are typed and filled by field name; batches round-trip by column name."""

from __future__ import annotations

import numpy as np
import pytest

from can_db import Mode
from telemetry.publisher import Telemetry
from telemetry.recorder import ENTITY, _mode_name
from telemetry.schema import STREAMS, ControlRow, SchemaError, TimingRow, TruthRow, pack, unpack


def _row(stream_name: str, k: float) -> ControlRow | TimingRow | TruthRow:
    row = STREAMS[stream_name].row
    return row(*(k + i for i in range(len(row._fields))))


def test_each_stream_is_its_row_type_split_into_times_and_values() -> None:
    assert STREAMS["ctrl/control"].row is ControlRow and STREAMS["ctrl/control"].times == ("mono",)
    assert STREAMS["plant/truth"].times == ("t", "mono")
    assert STREAMS["plant/truth"].values[4] == "accel" and STREAMS["plant/truth"].column("accel") == 4
    for s in STREAMS.values():
        assert s.times + s.values == s.row._fields


def test_a_batch_of_rows_round_trips_and_columns_are_found_by_name() -> None:
    for name, s in STREAMS.items():
        rows = [_row(name, 10.0 * k) for k in range(3)]
        times = np.array([r[: s.n_times] for r in rows], dtype=np.float64)
        values = np.array([r[s.n_times:] for r in rows], dtype=np.float32)
        got, seq, t, v = unpack(pack(s, 7, times, values))
        assert got is s and seq == 7 and np.array_equal(t, times)
        for k, r in enumerate(rows):
            for field in s.values:
                assert v[k, s.column(field)] == pytest.approx(getattr(r, field))


def test_telemetry_takes_only_the_stream_s_own_row_type() -> None:
    tel = Telemetry("v", "FL", "ctrl", ["control", "timing"], config_factory=lambda: None)
    tel.append("timing", TimingRow(mono=1.0, jitter_us=2.0, compute_us=3.0, latency_us=4.0, overruns=5))
    with pytest.raises(SchemaError, match="ctrl/control: a TimingRow, the stream takes ControlRow"):
        tel.append("control", TimingRow(1.0, 2.0, 3.0, 4.0, 5))  # type: ignore[arg-type]
    with pytest.raises(SchemaError):
        tel.append("timing", (1.0, 2.0, 3.0, 4.0, 5))  # type: ignore[arg-type]  # a bare tuple is refused


def test_the_recorder_names_every_recorded_column_of_the_schema_and_modes_by_can_db() -> None:
    for name, fields in ENTITY.items():
        assert set(fields) <= set(STREAMS[name].values), name
    assert _mode_name(int(Mode.FAILSAFE)) == "FAILSAFE" and _mode_name(9) == "?"
