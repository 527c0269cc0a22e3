"""End-to-end protection, AUTOSAR E2E Profile 2: a transmitter and a pure receiver.

:class:`E2ETransmitter` keeps each sent message's alive counter and fills in the
CRC (with the DataIDList entry of that counter). :class:`E2EReceiver` is a pure
checker with time passed in (it never reads a clock). Which ids a node sends and
receives, and their timeouts, come from the DBC (:func:`for_node`).

For every received frame :meth:`E2EReceiver.check` returns one classification
(:class:`E2EStatus`); only ``OK`` frames carry a decoded value. Silence is reported
by :meth:`E2EReceiver.poll` as ``TIMEOUT``, once per silent spell. Counts per class
and per frame id are kept for the status frame and summaries.

Rules (AUTOSAR E2E Profile 1/2 style):

* BAD_LENGTH: the payload length differs from the DBC length.
* CRC_ERROR: byte 0 differs from CRC-8H2F over bytes 1..n-1 and the data id that
  the message's DataIDList holds for the frame's counter.
* REPEATED: the alive counter equals the last accepted one.
* WRONG_SEQUENCE: the counter advanced by more than :data:`MAX_DELTA_COUNTER`
  (frames were lost); the receiver re-synchronises on it, so the next in-order frame
  is OK again.
* The first frame of an id, and the first after a TIMEOUT, is accepted (re-sync).
* BAD_VALUE: the frame passed every check above but a field holds a value its type
  does not have (a mode number no :class:`~can_db.database.Mode` names); it is counted
  and not used, never raised.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from can_db.crc import e2e_crc
from can_db.database import (
    Corner,
    Kind,
    Node,
    cycle_time_s,
    data_id_list,
    message,
    receive_ids,
    split_frame_id,
    transmits,
)
from can_db.frames import COUNTER_MODULO, FRAME_TYPES, Frame, decode_values, encode, encode_values

#: Largest accepted counter step between two accepted frames (1: every loss is flagged).
MAX_DELTA_COUNTER = 1
#: Default timeout in nominal periods of the message (GenMsgCycleTime).
TIMEOUT_PERIODS = 5.0
#: The DBC's cycle times are those of a 1 kHz loop (s); a slower bus stretches them (:func:`period_scale`).
NOMINAL_PERIOD_S = 1e-3


class E2EStatus(enum.Enum):
    OK = "ok"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"
    CRC_ERROR = "crc_error"
    BAD_LENGTH = "bad_length"
    TIMEOUT = "timeout"
    UNKNOWN_ID = "unknown_id"
    BAD_VALUE = "bad_value"


class Received(NamedTuple):
    """Result of one check; ``value`` is set only when ``status`` is OK."""

    status: E2EStatus
    frame_id: int
    counter: int | None
    value: Frame | None


@dataclass
class _Channel:
    length: int
    data_ids: tuple[int, ...]  # the DataIDList, indexed by the counter
    timeout: float
    last_counter: int | None = None
    last_ok_time: float = 0.0
    timed_out: bool = False
    ok: int = 0  # OK frames, kept apart from ``counts``: an enum key's hash is a Python call (hot path)
    counts: dict[E2EStatus, int] = field(default_factory=lambda: {s: 0 for s in E2EStatus})

    def all_counts(self) -> dict[E2EStatus, int]:
        return {**self.counts, E2EStatus.OK: self.ok}


def period_scale(period: float) -> float:
    """How much a bus run at ``period`` (s) stretches the DBC's cycle times: never below 1."""
    return max(1.0, period / NOMINAL_PERIOD_S)


def default_timeout(frame_id: int, periods: float = TIMEOUT_PERIODS, period_scale: float = 1.0) -> float:
    """``periods`` nominal cycle times of the message (scaled, e.g. for a slower bench)."""
    parts = split_frame_id(frame_id)
    if parts is None:
        raise KeyError(f"frame id 0x{frame_id:03X} is not in qcar.dbc")
    return periods * cycle_time_s(parts[0]) * period_scale


def _classify(ch: _Channel, payload: bytes | bytearray, t: float) -> E2EStatus:
    if len(payload) != ch.length:
        return E2EStatus.BAD_LENGTH
    counter = payload[1] & 0x0F
    if payload[0] != e2e_crc(payload, ch.data_ids[counter]):
        return E2EStatus.CRC_ERROR
    resync = ch.last_counter is None or ch.timed_out or (t - ch.last_ok_time) > ch.timeout
    if not resync:
        assert ch.last_counter is not None
        delta = (counter - ch.last_counter) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta > MAX_DELTA_COUNTER:
            ch.last_counter = counter  # re-synchronise: the next in-order frame is OK
            return E2EStatus.WRONG_SEQUENCE
    ch.last_counter = counter
    ch.last_ok_time = t
    ch.timed_out = False
    return E2EStatus.OK


class E2EReceiver:
    """Classify received frames for a set of frame ids.

    Parameters
    ----------
    frame_ids : iterable of int
        The ids this receiver accepts; any other id is UNKNOWN_ID.
    t0 : float
        Start time (s, any monotonic time base); silence is measured from it.
    timeouts : mapping of frame id to seconds, optional
        Default: :func:`default_timeout` of each id.
    """

    def __init__(self, frame_ids: Iterable[int], t0: float, timeouts: Mapping[int, float] | None = None) -> None:
        self._ch: dict[int, _Channel] = {}
        for fid in frame_ids:
            msg = message(fid)
            tmo = timeouts[fid] if timeouts and fid in timeouts else default_timeout(fid)
            self._ch[fid] = _Channel(length=msg.length, data_ids=data_id_list(fid), timeout=tmo, last_ok_time=t0)
        self.unknown = 0

    @classmethod
    def for_node(cls, node: Node, corner: Corner, t0: float, period: float = NOMINAL_PERIOD_S) -> E2EReceiver:
        """The receiver of what ``node`` receives for ``corner`` (DBC receivers), on a bus run at ``period``.

        Each id times out after :data:`TIMEOUT_PERIODS` of its DBC cycle time,
        stretched by :func:`period_scale` on a bus slower than 1 kHz.
        """
        ids = receive_ids(node, corner)
        scale = period_scale(period)
        return cls(ids, t0, {fid: default_timeout(fid, period_scale=scale) for fid in ids})

    @property
    def frame_ids(self) -> tuple[int, ...]:
        """The ids this receiver accepts."""
        return tuple(self._ch)

    def check(self, frame_id: int, payload: bytes | bytearray, t: float) -> Received:
        """Classify one frame received at time ``t``; decode it only if it is OK."""
        status, values = self._check(frame_id, payload, t)
        if status is E2EStatus.UNKNOWN_ID:
            return Received(status, frame_id, None, None)
        counter = payload[1] & 0x0F if len(payload) == self._ch[frame_id].length else None
        value = None if values is None else FRAME_TYPES[Kind(frame_id & ~0xF)](*values)
        return Received(status, frame_id, counter, value)

    def check_values(self, frame_id: int, payload: bytes | bytearray, t: float) -> list[Any] | None:
        """:meth:`check` for the hot path: an OK frame's field values (field order), else None.

        Counts as :meth:`check` does; builds no frame object and no :class:`Received`.
        """
        return self._check(frame_id, payload, t)[1]

    def _check(self, frame_id: int, payload: bytes | bytearray, t: float) -> tuple[E2EStatus, list[Any] | None]:
        ch = self._ch.get(frame_id)
        if ch is None:
            self.unknown += 1
            return E2EStatus.UNKNOWN_ID, None
        status = _classify(ch, payload, t)
        if status is not E2EStatus.OK:
            ch.counts[status] += 1
            return status, None
        try:
            values = decode_values(frame_id, payload)
        except ValueError:  # e.g. mode 7: CRC and sequence hold, the content does not
            ch.counts[E2EStatus.BAD_VALUE] += 1
            return E2EStatus.BAD_VALUE, None
        ch.ok += 1
        return status, values

    def poll(self, t: float) -> int:
        """Count a TIMEOUT for each id whose silence began to exceed its timeout at ``t``; how many did.

        Each silent spell counts once; :meth:`timed_out` tells which ids are in one. It
        builds nothing per call (it runs every cycle).
        """
        new = 0
        for ch in self._ch.values():
            if not ch.timed_out and (t - ch.last_ok_time) > ch.timeout:
                ch.timed_out = True
                ch.counts[E2EStatus.TIMEOUT] += 1
                new += 1
        return new

    def timed_out(self, frame_id: int) -> bool:
        """Whether ``frame_id`` is in a reported TIMEOUT spell."""
        return self._ch[frame_id].timed_out

    def counts(self, frame_id: int | None = None) -> dict[E2EStatus, int]:
        """Counts per class for one id, or summed over all ids (UNKNOWN_ID included)."""
        if frame_id is not None:
            return self._ch[frame_id].all_counts()
        total = {s: 0 for s in E2EStatus}
        for ch in self._ch.values():
            for s, n in ch.all_counts().items():
                total[s] += n
        total[E2EStatus.UNKNOWN_ID] += self.unknown
        return total

    def rejected(self) -> int:
        """Frames that did not pass (every class but OK and TIMEOUT)."""
        c = self.counts()
        return sum(n for s, n in c.items() if s not in (E2EStatus.OK, E2EStatus.TIMEOUT))



class E2ETransmitter:
    """E2E protection of what one node sends for one corner: counters and CRCs.

    Each message kind :func:`~can_db.database.transmits` lists for ``node`` gets its own
    alive counter, 0..15, advanced by one per frame built (AUTOSAR E2E Profile 2);
    :func:`~can_db.frames.encode` fills in the CRC with that counter's data id.

    Parameters
    ----------
    node : Node
        The sending node; building a frame of a kind it does not send is a ``KeyError``.
    corner : Corner
        The corner whose ids the frames get.
    """

    def __init__(self, node: Node, corner: Corner) -> None:
        self.node, self.corner = node, corner
        self._next: dict[Kind, int] = dict.fromkeys(transmits(node), 0)
        self.built = dict.fromkeys(self._next, 0)

    def next_counter(self, kind: Kind) -> int:
        """The counter the next frame of ``kind`` will carry."""
        return self._next[kind]

    def encode(self, frame: Frame) -> tuple[int, bytes]:
        """Frame id and protected payload of ``frame``; its kind's counter then advances.

        Raises
        ------
        SignalRangeError
            A value cannot be carried (the counter does not advance: no frame was built).
        KeyError
            ``node`` does not send this kind.
        """
        kind = frame.KIND
        n = self._next[kind]
        out = encode(frame, self.corner, n)
        self._next[kind] = (n + 1) % COUNTER_MODULO
        self.built[kind] += 1
        return out

    def encode_values(self, kind: Kind, values: tuple[Any, ...]) -> tuple[int, bytes]:
        """:meth:`encode` for the hot path: a frame of ``kind`` from its fields' values in field order.

        The same bytes and counter as ``encode(Type(*values))`` without building the frame object.
        """
        n = self._next[kind]
        frame_id = kind + self.corner
        out = frame_id, encode_values(frame_id, values, n)
        self._next[kind] = (n + 1) % COUNTER_MODULO
        self.built[kind] += 1
        return out
