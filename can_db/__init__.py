"""The qcar CAN contract: ``qcar.dbc``, typed frames, E2E protection and bus access.

Imports nothing of qcar's own; the controller, the emulator and the bench all talk
through this package.
"""

from can_db.crc import crc8_h2f, e2e_crc
from can_db.database import Corner, Kind, Mode, Node, cycle_time_s, database, dbc_path, receive_ids
from can_db.e2e import (
    MAX_DELTA_COUNTER,
    TIMEOUT_PERIODS,
    E2EReceiver,
    E2EStatus,
    E2ETransmitter,
    Received,
    period_scale,
)
from can_db.frames import (
    COUNTER_MODULO,
    CtrlHealth,
    CtrlInfo,
    CtrlStatus,
    ForceCommand,
    Frame,
    MassFrame,
    PlantStatus,
    SignalRangeError,
    StateFrame,
    decode,
    encode,
    wrap_count,
)

__all__ = [
    "COUNTER_MODULO",
    "MAX_DELTA_COUNTER",
    "TIMEOUT_PERIODS",
    "Corner",
    "CtrlHealth",
    "CtrlInfo",
    "CtrlStatus",
    "E2EReceiver",
    "E2EStatus",
    "E2ETransmitter",
    "ForceCommand",
    "Frame",
    "Kind",
    "MassFrame",
    "Mode",
    "Node",
    "PlantStatus",
    "Received",
    "SignalRangeError",
    "StateFrame",
    "crc8_h2f",
    "cycle_time_s",
    "database",
    "dbc_path",
    "decode",
    "e2e_crc",
    "encode",
    "period_scale",
    "receive_ids",
    "wrap_count",
]
