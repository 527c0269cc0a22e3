"""Loop-safe telemetry publishing.

The real-time loop calls :meth:`Telemetry.append`: it writes one row into a
preallocated buffer (no allocation, no I/O, a lock held for two row copies). A
publisher thread swaps the buffers every ``batch_period`` and publishes each stream's
rows as one batch (:mod:`telemetry.schema`) with congestion control DROP, so a slow,
frozen or absent subscriber can never make the loop wait. Rows that arrive while
a buffer is full are dropped and counted; so are failed puts, the first one's
reason said once in the log and kept in :meth:`Telemetry.stats`. zenoh is opened in the
publisher thread, so a slow start-up never delays the loop either.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from qcar_rt.errortally import ErrorTally
from qcar_rt.stats import Histogram
from telemetry.schema import STREAMS, Row, SchemaError, Stream, pack

DEFAULT_BATCH_PERIOD = 0.025  # s: 40 puts a second per stream; finer than a reviewer reads off a plot
DEFAULT_CAPACITY = 4096  # rows per stream and buffer: 4 s at 1 kHz before anything is dropped


class _Buffer:
    __slots__ = ("n", "times", "values")

    def __init__(self, stream: Stream, capacity: int) -> None:
        self.times = np.empty((capacity, len(stream.times)))
        self.values = np.empty((capacity, len(stream.values)), dtype=np.float32)
        self.n = 0


class _Channel:
    def __init__(self, stream: Stream, capacity: int) -> None:
        self.stream = stream
        self.active = _Buffer(stream, capacity)
        self.spare = _Buffer(stream, capacity)
        self.capacity = capacity
        self.seq = 0
        self.dropped = 0


class Telemetry:
    """Publishes ``streams`` of ``source`` ("ctrl" or "plant") under ``qcar/<vehicle>/<corner>/...``.

    Parameters
    ----------
    config_factory : callable returning a zenoh.Config
        Called in the publisher thread (see :func:`telemetry.zconfig.make_config`).
    """

    def __init__(self, vehicle: str, corner: str, source: str, streams: Sequence[str],
                 config_factory: Callable[[], Any], batch_period: float = DEFAULT_BATCH_PERIOD,
                 capacity: int = DEFAULT_CAPACITY, log: Callable[[str], None] | None = None) -> None:
        self.prefix = f"qcar/{vehicle}/{corner}/{source}"
        self._ch = {}
        for name in streams:
            st = STREAMS[f"{source}/{name}"]
            self._ch[name] = _Channel(st, capacity)
        self._config_factory = config_factory
        self.batch_period = batch_period
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"qcar-telemetry-{source}", daemon=True)
        self._log = log or (lambda msg: print(f"telemetry: {msg}", file=sys.stderr, flush=True))
        self.batches = 0
        self.bytes = 0
        self.put_errors = ErrorTally()
        self.publish_cost = Histogram()
        self.opened = threading.Event()
        self.error: str | None = None

    # --- loop side ------------------------------------------------------------------

    def append(self, stream: str, row: Row) -> None:
        """Queue one row of ``stream``, a row of its type (real-time safe: bounded, never blocks on I/O).

        Raises
        ------
        SchemaError
            If ``row`` is not the stream's row type (a producer out of step with the schema).
        """
        ch = self._ch[stream]
        if type(row) is not ch.stream.row:
            raise SchemaError(f"{ch.stream.name}: a {type(row).__name__}, the stream takes {ch.stream.row.__name__}")
        nt = ch.stream.n_times
        with self._lock:
            buf = ch.active
            if buf.n >= ch.capacity:
                ch.dropped += 1
                return
            buf.times[buf.n] = row[:nt]
            buf.values[buf.n] = row[nt:]
            buf.n += 1

    # --- publisher thread ---------------------------------------------------------------

    def start(self) -> Telemetry:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            import zenoh

            session = zenoh.open(self._config_factory())
        except Exception as exc:  # no zenoh, bad config: keep the loop running, say why once
            self.error = f"{type(exc).__name__}: {exc}"
            self._log(f"disabled ({self.error})")
            self.opened.set()
            self._discard_until_stopped()
            return
        token = session.liveliness().declare_token(self.prefix)
        pubs = {name: session.declare_publisher(f"{self.prefix}/{name}",
                                                congestion_control=zenoh.CongestionControl.DROP)
                for name in self._ch}
        self.opened.set()
        try:
            while not self._stop.wait(self.batch_period):
                self._publish(pubs)
            self._publish(pubs)  # the rows of the last period
        finally:
            token.undeclare()
            for p in pubs.values():
                p.undeclare()
            session.close()

    def _swap(self, ch: _Channel) -> _Buffer:
        with self._lock:
            full, ch.active = ch.active, ch.spare
            ch.spare = full
            ch.active.n = 0
        return full

    def _publish(self, pubs: dict[str, Any]) -> None:
        for name, ch in self._ch.items():
            full = self._swap(ch)
            if full.n == 0:
                continue
            t = time.perf_counter()
            payload = pack(ch.stream, ch.seq, full.times[: full.n], full.values[: full.n])
            try:
                pubs[name].put(payload)
            except Exception as exc:  # the loop runs on; the operator learns why once, and the count goes on
                first = self.put_errors.note(exc, f"{ch.stream.name}: ")
                if first is not None:
                    self._log(f"a put failed ({first}); later failures are counted in put_errors")
            else:
                self.batches += 1
                self.bytes += len(payload)
            ch.seq += 1
            self.publish_cost.add(time.perf_counter() - t)

    def _discard_until_stopped(self) -> None:
        while not self._stop.wait(self.batch_period):
            for ch in self._ch.values():
                ch.dropped += self._swap(ch).n

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def stats(self) -> dict[str, Any]:
        return {
            "key_prefix": self.prefix,
            "batches": self.batches,
            "bytes": self.bytes,
            "dropped_rows": {name: ch.dropped for name, ch in self._ch.items()},
            "put_errors": self.put_errors.count,
            "first_put_error": self.put_errors.first,
            "publish_cost_us": self.publish_cost.summary(1e6),
            "error": self.error,
        }


def start_telemetry(vehicle: str, corner: str, source: str, connect: list[str] | None, config_file: str | None,
                    log: Callable[[str], None] | None = None, wait_s: float = 0.0) -> Telemetry:
    """The one way every tool starts publishing: every stream of ``source`` ("ctrl" or "plant"), started.

    ``connect`` / ``config_file`` are the CLI's zenoh options (:func:`telemetry.zconfig.factory`:
    loopback only unless told otherwise). With ``wait_s`` > 0 it waits that long for the
    session to open (for a caller that is not yet real-time).

    Raises
    ------
    telemetry.zconfig.ZenohConfigError
        zenoh is not installed, or the config file is bad (raised here, before any thread).
    """
    from telemetry.zconfig import factory

    zfac = factory(connect, config_file)
    streams = tuple(name.split("/", 1)[1] for name in STREAMS if name.startswith(f"{source}/"))
    tel = Telemetry(vehicle, corner, source, streams, zfac, log=log).start()
    if wait_s > 0:
        tel.opened.wait(wait_s)
    return tel
