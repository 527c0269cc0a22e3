"""The telemetry payload: a compact little-endian binary batch with a schema version.

Layout of one batch::

    magic  b"QT"   2 bytes
    version        u8   (SCHEMA_VERSION)
    stream code    u8   (STREAMS[...].code)
    rows           u16
    sequence       u32  (per publisher and stream; gaps = lost batches)
    time columns   rows x len(times) float64, row-major
    value columns  rows x len(values) float32, row-major

Each stream's row is a NamedTuple (:class:`ControlRow`, :class:`TimingRow`,
:class:`TruthRow`): producers fill it by field name, the publisher splits it into the
time and value columns, readers find a column by name (:meth:`Stream.column`).

Times are float64 (monotonic or simulated seconds); values float32 (7 digits, far
below what a reviewer reads off a plot). A 1 kHz stream of 12 values costs ~56 kB/s.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

MAGIC = b"QT"
SCHEMA_VERSION = 3  # 2: ctrl/control gained fallback and premise_mismatch; 3: the health estimate and bank member
_HEADER = struct.Struct("<2sBBHI")


class SchemaError(ValueError):
    """A payload that is not a qcar telemetry batch of a known version."""


class ControlRow(NamedTuple):
    """``ctrl/control``, one per cycle: what the law saw and did (eq. 11)."""

    mono: float  # monotonic s (time column)
    x1: float
    x2: float
    x3: float
    x4: float
    h1: float
    h2: float
    h3: float
    h4: float
    force: float
    mode: int  # can_db.Mode value
    saturated: bool
    premise_clamped: bool
    fallback: bool  # masses stale: the fallback gain acted
    premise_mismatch: bool  # the weights moved more over dbar + premise age than the certified delta
    m_a_est: float = math.nan  # the controller's actuator-effectiveness estimate (controller.health)
    m_a_confidence: float = 0.0
    degraded: bool = False
    member: int = -1  # the bank member acting (controller.bank; -1: the safe member or no bank)


class TimingRow(NamedTuple):
    """``ctrl/timing``, one per cycle: the loop's own timing."""

    mono: float  # monotonic s (time column)
    jitter_us: float
    compute_us: float
    latency_us: float
    overruns: int


class TruthRow(NamedTuple):
    """``plant/truth``, one per physics frame: the emulator's truth at the frame's end."""

    t: float  # simulated s (time column)
    mono: float  # monotonic s (time column)
    x1: float
    x2: float
    x3: float
    x4: float
    accel: float
    stroke_ratio: float
    tire_ratio: float
    applied_force: float
    m_a: float
    delay: float
    zr: float
    cmd_timeout: bool


Row = ControlRow | TimingRow | TruthRow


@dataclass(frozen=True)
class Stream:
    """One telemetry stream: its name, wire code and row type; the first ``n_times`` fields are times."""

    name: str  # "<source>/<stream>"
    code: int
    row: type[Row]
    n_times: int

    @property
    def times(self) -> tuple[str, ...]:
        return self.row._fields[: self.n_times]

    @property
    def values(self) -> tuple[str, ...]:
        return self.row._fields[self.n_times:]

    def column(self, name: str) -> int:
        """Index of value field ``name`` in a batch's value columns."""
        return self.values.index(name)


STREAMS = {s.name: s for s in (
    Stream("ctrl/control", 1, ControlRow, 1),
    Stream("ctrl/timing", 2, TimingRow, 1),
    Stream("plant/truth", 3, TruthRow, 2),
)}
BY_CODE = {s.code: s for s in STREAMS.values()}


def pack(stream: Stream, seq: int, times: NDArray[np.float64], values: NDArray[np.float32]) -> bytes:
    """One batch; ``times`` (rows, len(times)), ``values`` (rows, len(values))."""
    rows = times.shape[0]
    if times.shape != (rows, len(stream.times)) or values.shape != (rows, len(stream.values)):
        raise SchemaError(f"{stream.name}: shapes {times.shape}, {values.shape} do not match the schema")
    return (_HEADER.pack(MAGIC, SCHEMA_VERSION, stream.code, rows, seq & 0xFFFFFFFF)
            + np.ascontiguousarray(times, dtype="<f8").tobytes()
            + np.ascontiguousarray(values, dtype="<f4").tobytes())


def unpack(payload: bytes) -> tuple[Stream, int, NDArray[np.float64], NDArray[np.float32]]:
    """(stream, sequence, times, values) of one batch; :class:`SchemaError` if it is not one."""
    if len(payload) < _HEADER.size:
        raise SchemaError("payload shorter than the header")
    magic, version, code, rows, seq = _HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise SchemaError("not a qcar telemetry batch (bad magic)")
    if version != SCHEMA_VERSION:
        raise SchemaError(f"telemetry schema version {version}, this reader knows {SCHEMA_VERSION}")
    stream = BY_CODE.get(code)
    if stream is None:
        raise SchemaError(f"unknown stream code {code}")
    nt, nv = len(stream.times), len(stream.values)
    need = _HEADER.size + rows * (8 * nt + 4 * nv)
    if len(payload) != need:
        raise SchemaError(f"{stream.name}: {len(payload)} bytes, expected {need} for {rows} rows")
    if rows == 0:
        raise SchemaError(f"{stream.name}: an empty batch (0 rows)")
    off = _HEADER.size
    times = np.frombuffer(payload, dtype="<f8", count=rows * nt, offset=off).reshape(rows, nt)
    values = np.frombuffer(payload, dtype="<f4", count=rows * nv, offset=off + 8 * rows * nt).reshape(rows, nv)
    if not np.all(np.isfinite(times)):
        raise SchemaError(f"{stream.name}: non-finite time stamps")
    return stream, seq, times, values
