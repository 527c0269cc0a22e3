"""Reading a qcar ``.rrd`` back in tests: scalar series with both time lines, legend names, properties."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Recording:
    """What a recording holds, by entity path."""

    values: dict[str, np.ndarray] = field(default_factory=dict)
    plant_time: dict[str, np.ndarray] = field(default_factory=dict)  # s
    wall_time: dict[str, np.ndarray] = field(default_factory=dict)  # s since the epoch (where the chunk has it)
    labels: dict[str, str] = field(default_factory=dict)  # SeriesLines names
    properties: dict[str, dict[str, object]] = field(default_factory=dict)  # group -> field -> value
    name: str | None = None
    texts: dict[str, list[str]] = field(default_factory=dict)


TIMES = ("plant_time", "wall_time")


def _seconds(arr: object) -> np.ndarray:
    """A duration or timestamp column (ns) in seconds."""
    import pyarrow as pa

    return np.asarray(arr.cast(pa.int64()).to_numpy(zero_copy_only=False), dtype=np.float64) / 1e9  # type: ignore[attr-defined]


def read_rrd(path: Path) -> Recording:
    from rerun.chunk import RrdReader

    out = Recording()
    parts: dict[str, dict[str, list[np.ndarray]]] = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        names = rb.schema.names
        ent = str(chunk.entity_path)
        col = {n: rb.column(names.index(n)).to_pylist() for n in names if n not in ("rerun.controls.RowId", *TIMES)}
        times = {n: _seconds(rb.column(names.index(n))) for n in TIMES if n in names}
        if ent == "/__properties" and "RecordingInfo:name" in col:
            out.name = col["RecordingInfo:name"][0][0]
        elif ent.startswith("/__properties/"):
            out.properties[ent.split("/")[-1]] = {k: v[0][0] for k, v in col.items()}
        elif "SeriesLines:names" in col:
            out.labels[ent] = col["SeriesLines:names"][0][0]
        elif "Scalars:scalars" in col:
            p = parts.setdefault(ent, {"v": [], "t": [], "w": []})
            p["v"].append(np.array([v[0] for v in col["Scalars:scalars"]]))
            p["t"].append(times["plant_time"])
            if "wall_time" in times:
                p["w"].append(times["wall_time"])
        elif "TextLog:text" in col:
            out.texts.setdefault(ent, []).extend(v[0] for v in col["TextLog:text"])
    for ent, p in parts.items():
        out.values[ent] = np.concatenate(p["v"])
        out.plant_time[ent] = np.concatenate(p["t"])
        if len(p["w"]) == len(p["t"]):
            out.wall_time[ent] = np.concatenate(p["w"])
    return out
