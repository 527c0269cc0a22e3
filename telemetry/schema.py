"""The telemetry payload: a compact little-endian binary batch with a schema version.

Layout of one batch::

    magic  b"QT"   2 bytes
    version        u8   (SCHEMA_VERSION)
    stream code    u8   (STREAMS[...].code)
    rows           u16
    sequence       u32  (per publisher and stream; gaps = lost batches)
    time columns   rows x len(times) float64, row-major
    value columns  rows x len(values) float32, row-major

Times are float64 (monotonic or simulated seconds); values float32 (7 digits, far
below what a reviewer reads off a plot). A 1 kHz stream of 12 values costs ~56 kB/s.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

MAGIC = b"QT"
SCHEMA_VERSION = 1
_HEADER = struct.Struct("<2sBBHI")


class SchemaError(ValueError):
    """A payload that is not a qcar telemetry batch of a known version."""


@dataclass(frozen=True)
class Stream:
    name: str  # "<source>/<stream>"
    code: int
    times: tuple[str, ...]
    values: tuple[str, ...]


STREAMS = {s.name: s for s in (
    Stream("ctrl/control", 1, ("mono",),
           ("x1", "x2", "x3", "x4", "h1", "h2", "h3", "h4", "force", "mode", "saturated", "premise_clamped")),
    Stream("ctrl/timing", 2, ("mono",), ("jitter_us", "compute_us", "latency_us", "overruns")),
    Stream("plant/truth", 3, ("t", "mono"),
           ("x1", "x2", "x3", "x4", "accel", "stroke_ratio", "tire_ratio", "applied_force", "m_a", "delay", "zr",
            "cmd_timeout")),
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
