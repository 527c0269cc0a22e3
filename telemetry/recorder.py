"""``qcar-record``: subscribe to qcar telemetry over zenoh and write a rerun ``.rrd`` recording.

    qcar-record --out run.rrd [--duration S] [--key 'qcar/**'] [--listen tcp/127.0.0.1:7447]
                [--connect ENDPOINT] [--zenoh-config FILE]

By default it listens on ``tcp/127.0.0.1:7447``, where ``qcar-ctrl --telemetry`` and
``qcar-plant --telemetry`` connect (loopback only, scouting off). Every second the
received batches go to the file as columns (``send_columns``, one call per entity and
flush, not one per sample) on the plant's time line ``plant_time``: the plant's
samples carry their simulated time; the controller's monotonic stamps are mapped onto
it with the offset the plant's samples show (both processes on one host). A blueprint
puts body acceleration, stroke ratio with its ±1 limits, tyre-load ratio with its
limit, commanded vs applied force, membership weights, loop timing and mode changes
on screen. SIGINT/SIGTERM (or ``--duration``) end the recording cleanly: the file is
always a valid recording.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from can_db import Mode
from qcar_rt.log import get_logger
from qcar_rt.version import add_version
from telemetry.schema import STREAMS, SchemaError, Stream, unpack
from telemetry.zconfig import DEFAULT_ENDPOINT, ZenohConfigError

#: Entity path (under /<corner>/<source>) and scale of each recorded value column, by stream and field name.
ENTITY: dict[str, dict[str, tuple[str, float]]] = {
    "plant/truth": {
        **{n: (f"state/{n}", 1.0) for n in ("x1", "x2", "x3", "x4")},
        **{n: (n, 1.0) for n in ("accel", "stroke_ratio", "tire_ratio", "applied_force", "m_a", "cmd_timeout")},
        "delay": ("delay_ms", 1e3), "zr": ("road_zr", 1.0)},
    "ctrl/control": {
        **{n: (f"state/{n}", 1.0) for n in ("x1", "x2", "x3", "x4")},
        **{n: (f"h/{n}", 1.0) for n in ("h1", "h2", "h3", "h4")},
        "force": ("force", 1.0), "mode": ("mode", 1.0)},
    "ctrl/timing": {n: (f"timing/{n}", 1.0) for n in ("jitter_us", "compute_us", "latency_us", "overruns")},
}


def _mode_name(value: int) -> str:
    try:
        return Mode(value).name
    except ValueError:
        return "?"
TIMELINE = "plant_time"
FLUSH_PERIOD = 1.0

#: A forward jump of the batch sequence larger than this is a restart or a forgery, not that many lost batches.
MAX_LOST_GAP = 10_000

_say = get_logger("qcar-record").info


@dataclass
class _Corner:
    """What has been seen of one corner."""

    offset: float = math.inf  # min(mono - t) over plant samples: the plant's time line on the monotonic clock
    pending_ctrl: list[tuple[str, NDArray[np.float64], NDArray[np.float32]]] = field(default_factory=list)
    last_mode: int | None = None
    samples: collections.Counter[str] = field(default_factory=collections.Counter)


class Recorder:
    """Turns telemetry batches into rerun columns; :meth:`flush` writes what has arrived."""

    def __init__(self, rec: Any) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.inbox: collections.deque[tuple[str, bytes]] = collections.deque()
        self.corners: dict[str, _Corner] = {}
        self.events: list[tuple[str, float | None, str]] = []  # (corner, plant time or None, text)
        self.batches = 0
        self.bytes = 0
        self.bad = 0
        self.lost = 0
        self.out_of_order = 0  # a batch whose sequence number went back (duplicate, reordered, a peer restarted)
        self.resyncs = 0  # a forward jump larger than MAX_LOST_GAP: not counted as lost batches
        self._seq: dict[tuple[str, int], int] = {}
        self._blueprint_for: set[str] = set()
        # columns gathered between flushes: one rerun chunk per entity per flush, not per batch
        # (a chunk per 25 ms batch made the file 12x the telemetry it holds)
        self._cols: dict[str, tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]] = {}

    # called from zenoh's threads: only queue
    def on_sample(self, key: str, payload: bytes) -> None:
        self.inbox.append((key, payload))

    def on_liveliness(self, key: str, alive: bool) -> None:
        parts = key.split("/")
        corner = parts[2] if len(parts) > 3 else "?"
        self.events.append((corner, None, f"{key} {'up' if alive else 'down'}"))
        _say(f"{key} {'is up' if alive else 'went away'}")

    def flush(self) -> None:
        while self.inbox:
            key, payload = self.inbox.popleft()
            try:
                self._ingest(key, payload)
            except (ValueError, TypeError, IndexError, KeyError):  # any other malformed input: drop it, count it
                self.bad += 1
        for corner, st in self.corners.items():
            if st.pending_ctrl and math.isfinite(st.offset):
                for name, times, values in st.pending_ctrl:
                    self._write_ctrl(corner, st, name, times[:, 0] - st.offset, values)
                st.pending_ctrl.clear()
        self._send_cols()
        self._write_events()
        for corner in self.corners:
            if corner not in self._blueprint_for:
                self._blueprint_for.add(corner)
                self.rec.send_blueprint(blueprint(sorted(self._blueprint_for)))

    def finish(self) -> None:
        self.flush()
        for corner, st in self.corners.items():  # no plant seen: fall back to the controller's own clock
            if st.pending_ctrl:
                t0 = min(float(t[0, 0]) for _, t, _ in st.pending_ctrl)
                for name, times, values in st.pending_ctrl:
                    self._write_ctrl(corner, st, name, times[:, 0] - t0, values)
                st.pending_ctrl.clear()
        self._send_cols()
        self._write_events()

    def _ingest(self, key: str, payload: bytes) -> None:
        try:
            stream, seq, times, values = unpack(payload)
        except SchemaError:
            self.bad += 1
            return
        last = self._seq.get((key, stream.code))
        if last is not None and seq != (last + 1) & 0xFFFFFFFF:
            gap = (seq - last - 1) & 0xFFFFFFFF
            if gap >= 1 << 31:  # behind the last one (mod 2^32)
                self.out_of_order += 1
                return
            if gap > MAX_LOST_GAP:
                self.resyncs += 1
            else:
                self.lost += gap
        self._seq[(key, stream.code)] = seq
        self.batches += 1
        self.bytes += len(payload)
        parts = key.split("/")  # qcar/<vehicle>/<corner>/<source>/<stream>
        corner = parts[2] if len(parts) >= 5 else "unknown"
        st = self.corners.setdefault(corner, _Corner())
        st.samples[stream.name] += times.shape[0]
        if stream.name == "plant/truth":
            st.offset = min(st.offset, float(np.min(times[:, 1] - times[:, 0])))
            self._write_plant(corner, times[:, 0], values)
        else:
            st.pending_ctrl.append((stream.name, times, values))

    def _col(self, path: str, t: NDArray[np.float64], v: NDArray[Any]) -> None:
        ts, vs = self._cols.setdefault(path, ([], []))
        ts.append(np.asarray(t, dtype=np.float64))
        vs.append(np.asarray(v, dtype=np.float64))

    def _send_cols(self) -> None:
        rr = self.rr
        for path, (ts, vs) in self._cols.items():
            if ts:
                self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.concatenate(ts))],
                                      columns=rr.Scalars.columns(scalars=np.concatenate(vs)))
        self._cols.clear()

    def _write_plant(self, corner: str, t: NDArray[np.float64], v: NDArray[np.float32]) -> None:
        self._write_columns(f"/{corner}/plant", STREAMS["plant/truth"], t, v)
        ends = np.array([t[0], t[-1]])
        for name, level in (("stroke_upper", 1.0), ("stroke_lower", -1.0), ("tire_upper", 1.0)):
            self._col(f"/{corner}/limits/{name}", ends, np.full(2, level))

    def _write_columns(self, prefix: str, stream: Stream, t: NDArray[np.float64], v: NDArray[np.float32]) -> None:
        """Each recorded value column of ``stream`` under its entity path (:data:`ENTITY`), by field name."""
        for name, (path, scale) in ENTITY[stream.name].items():
            col = v[:, stream.column(name)]
            self._col(f"{prefix}/{path}", t, col if scale == 1.0 else col * scale)

    def _write_ctrl(self, corner: str, st: _Corner, name: str, t: NDArray[np.float64],
                    v: NDArray[np.float32]) -> None:
        stream = STREAMS[name]
        self._write_columns(f"/{corner}/ctrl", stream, t, v)
        if name == "ctrl/control":
            modes = v[:, stream.column("mode")].astype(int)
            for k in range(modes.size):
                if modes[k] != st.last_mode:
                    old = _mode_name(st.last_mode) if st.last_mode is not None else "start"
                    self.events.append((corner, float(t[k]), f"mode {old} -> {_mode_name(int(modes[k]))}"))
                    st.last_mode = int(modes[k])

    def _write_events(self) -> None:
        rr = self.rr
        by_corner: dict[str, list[tuple[float, str]]] = collections.defaultdict(list)
        keep: list[tuple[str, float | None, str]] = []
        for corner, t, text in self.events:
            if t is None:
                st = self.corners.get(corner)
                if st is None or not math.isfinite(st.offset):
                    keep.append((corner, t, text))  # no time line yet
                    continue
                t = time.monotonic() - st.offset
            by_corner[corner].append((t, text))
        self.events = keep
        for corner, evs in by_corner.items():
            evs.sort()
            self.rec.send_columns(f"/{corner}/events", indexes=[rr.TimeColumn(TIMELINE, duration=[t for t, _ in evs])],
                                  columns=rr.TextLog.columns(text=[s for _, s in evs]))


def blueprint(corners: list[str]) -> Any:
    """One column of time-series panels per corner, what a reviewer wants first."""
    import rerun.blueprint as rrb

    cols = []
    for c in corners:
        cols.append(rrb.Vertical(
            rrb.TimeSeriesView(name=f"{c} body acceleration (m/s²)", origin=f"/{c}/plant/accel"),
            rrb.TimeSeriesView(name=f"{c} stroke ratio x1/zmax (limits ±1)",
                               contents=[f"/{c}/plant/stroke_ratio", f"/{c}/limits/stroke_upper",
                                         f"/{c}/limits/stroke_lower"]),
            rrb.TimeSeriesView(name=f"{c} tyre-load ratio (limit 1)",
                               contents=[f"/{c}/plant/tire_ratio", f"/{c}/limits/tire_upper"]),
            rrb.TimeSeriesView(name=f"{c} force: commanded vs applied (N)",
                               contents=[f"/{c}/ctrl/force", f"/{c}/plant/applied_force"]),
            rrb.TimeSeriesView(name=f"{c} membership weights h1..h4", origin=f"/{c}/ctrl/h"),
            rrb.TimeSeriesView(name=f"{c} loop timing (µs)", origin=f"/{c}/ctrl/timing"),
            rrb.TextLogView(name=f"{c} mode changes", origin=f"/{c}/events"),
        ))
    return rrb.Blueprint(rrb.Horizontal(*cols) if len(cols) > 1 else cols[0], collapse_panels=True)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qcar-record", description=(__doc__ or "").split("\n\n")[0].replace("``", ""),
                                epilog="Open the result with `rerun run.rrd` (disable rerun's analytics first: "
                                       "`rerun analytics disable`).")
    add_version(p)
    p.add_argument("--out", required=True, help="the .rrd file to write")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--key", default="qcar/**", help="zenoh key expression to record (default 'qcar/**')")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"zenoh endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (a router)")
    p.add_argument("--zenoh-config", metavar="FILE", help="full zenoh JSON5 config instead of the options above")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from qcar_rt.files import FileProblemError, writable_output

    out = os.path.abspath(args.out)
    try:
        writable_output(out, "--out")
    except FileProblemError as exc:
        _say(str(exc))
        return 2
    if args.duration is not None and not args.duration > 0:
        _say("--duration must be > 0")
        return 2
    try:
        import rerun as rr
        import zenoh

        from telemetry.zconfig import check_config_file, make_config

        if args.zenoh_config:
            check_config_file(args.zenoh_config)
        cfg = make_config(connect=args.connect or [], listen=args.listen or [DEFAULT_ENDPOINT],
                          config_file=args.zenoh_config)
    except ImportError as exc:
        _say(f"recording needs eclipse-zenoh and rerun-sdk ({exc}): pip install 'qcar[record]'")
        return 2
    except ZenohConfigError as exc:
        _say(str(exc))
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    rec = rr.RecordingStream("qcar", send_properties=False)
    rec.save(out)
    recorder = Recorder(rec)
    try:
        session = zenoh.open(cfg)
    except Exception as exc:
        _say(f"cannot open zenoh: {exc}")
        rec.disconnect()
        return 1
    sub = session.declare_subscriber(args.key, lambda s: recorder.on_sample(str(s.key_expr), s.payload.to_bytes()))
    live = session.liveliness().declare_subscriber(
        args.key, lambda s: recorder.on_liveliness(str(s.key_expr), s.kind == zenoh.SampleKind.PUT), history=True)
    _say(f"recording '{args.key}' to {out} (listening on {', '.join(args.listen or [DEFAULT_ENDPOINT])})")
    print("ready", flush=True)
    wall0, cpu0 = time.monotonic(), time.process_time()
    end = None if args.duration is None else wall0 + args.duration
    while not stop.is_set() and (end is None or time.monotonic() < end):
        stop.wait(FLUSH_PERIOD if end is None else max(0.0, min(FLUSH_PERIOD, end - time.monotonic())))
        recorder.flush()
    sub.undeclare()
    live.undeclare()
    session.close()
    recorder.finish()
    rec.flush()
    rec.disconnect()
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    samples = {f"{c}/{k}": n for c, st in recorder.corners.items() for k, n in st.samples.items()}
    rate = recorder.bytes / max(wall, 1e-9)
    size = os.path.getsize(out) if os.path.exists(out) else 0
    _say(f"wrote {out} ({size} bytes): {recorder.batches} batches of {recorder.bytes} telemetry bytes "
         f"({rate:.0f} B/s), lost batches "
         f"{recorder.lost}, bad {recorder.bad}, out of order {recorder.out_of_order}, resyncs {recorder.resyncs}, "
         f"samples {samples}, CPU {100 * cpu / max(wall, 1e-9):.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
