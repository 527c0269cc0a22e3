"""The CAN database ``qcar.dbc``: loading, corners, message kinds and frame ids."""

from __future__ import annotations

import enum
from functools import cache
from importlib import resources
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

#: Id layout: base id of a message kind + corner offset.
CORNER_OFFSET_MAX = 3


class Corner(enum.IntEnum):
    """Wheel corner; its value is the frame-id offset."""

    FL = 0
    FR = 1
    RL = 2
    RR = 3

    @classmethod
    def parse(cls, text: str) -> Corner:
        try:
            return cls[text.upper()]
        except KeyError:
            raise ValueError(f"unknown corner {text!r}; expected one of FL, FR, RL, RR") from None


class Kind(enum.IntEnum):
    """Message kinds; the value is the base frame id (FL corner)."""

    FORCE_CMD = 0x100
    STATE = 0x110
    MASS = 0x120
    CTRL_STATUS = 0x180
    CTRL_INFO = 0x190
    PLANT_STATUS = 0x1A0
    CTRL_HEALTH = 0x1B0

    def frame_id(self, corner: Corner) -> int:
        return int(self) + int(corner)


class Mode(enum.IntEnum):
    """Controller mode as carried in FORCE_CMD and CTRL_STATUS."""

    INIT = 0
    ACTIVE = 1
    DEGRADED = 2
    FAILSAFE = 3
    STOPPED = 4


def dbc_path() -> Path:
    """Path of the shipped ``qcar.dbc``."""
    return Path(str(resources.files("can_db").joinpath("qcar.dbc")))


@cache
def database() -> Database:
    """The parsed database (strict: overlapping or out-of-frame signals are errors)."""
    db = cantools.database.load_file(dbc_path(), strict=True)
    assert isinstance(db, Database)
    return db


def split_frame_id(frame_id: int) -> tuple[Kind, Corner] | None:
    """(kind, corner) of a qcar frame id, or ``None`` if it is not one of ours."""
    base, offset = frame_id & ~0xF, frame_id & 0xF
    if offset > CORNER_OFFSET_MAX:
        return None
    try:
        return Kind(base), Corner(offset)
    except ValueError:
        return None


def message(frame_id: int) -> Message:
    """cantools message for a frame id (KeyError if unknown)."""
    return database().get_message_by_frame_id(frame_id)


#: Alive counter values of AUTOSAR E2E Profile 2 (0..15); the DataIDList has one data id per value.
DATA_IDS_PER_LIST = 16


class DbcContractError(ValueError):
    """``qcar.dbc`` lacks something the contract needs (names the message and attribute)."""


@cache
def data_id_list(frame_id: int) -> tuple[int, ...]:
    """E2E Profile 2 DataIDList of a frame id: 16 data ids, indexed by the alive counter.

    Read from the DBC string attribute ``E2E_DataIDList`` (16 hex bytes separated by spaces).
    """
    msg = message(frame_id)
    assert msg.dbc is not None
    attr = msg.dbc.attributes.get("E2E_DataIDList")
    try:
        ids = tuple(int(b, 16) for b in str(attr.value).split()) if attr is not None else ()
    except ValueError:
        ids = ()
    if len(ids) != DATA_IDS_PER_LIST or not all(0 <= i <= 0xFF for i in ids):
        raise DbcContractError(f"{msg.name}: E2E_DataIDList must be {DATA_IDS_PER_LIST} hex bytes")
    return ids


class Node(enum.Enum):
    """Bus nodes of ``qcar.dbc`` (``BU_``); the value is the DBC node name."""

    CTRL = "QCAR_CTRL"
    PLANT = "QCAR_PLANT"
    BENCH = "QCAR_BENCH"  # the HIL observer and qcar-mon: read-only


@cache
def transmits(node: Node) -> tuple[Kind, ...]:
    """Message kinds ``node`` sends (the DBC senders), in :class:`Kind` order."""
    return tuple(k for k in Kind if node.value in message(k.frame_id(Corner.FL)).senders)


@cache
def receives(node: Node) -> tuple[Kind, ...]:
    """Message kinds ``node`` receives (the DBC receivers of the messages' signals), in :class:`Kind` order."""
    return tuple(k for k in Kind if node.value in message(k.frame_id(Corner.FL)).receivers)


def receive_ids(node: Node, corner: Corner) -> tuple[int, ...]:
    """Frame ids ``node`` receives for ``corner``: what its bus filters and E2E receiver take."""
    return tuple(k.frame_id(corner) for k in receives(node))


def cycle_time_s(kind: Kind) -> float:
    """Nominal period of a message kind from ``GenMsgCycleTime``."""
    ms = message(kind.frame_id(Corner.FL)).cycle_time
    assert ms is not None
    return ms / 1000.0
