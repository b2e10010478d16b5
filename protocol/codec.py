"""The project's CAN codec: the public names every node imports (``from protocol import codec``).

The work is split by job: :mod:`protocol.dbc` loads the one DBC and holds the compiled codec
(:mod:`protocol.layout`, generated shifts and masks with range checks on the raw integers, the
table-driven CRC of :mod:`protocol.crc`); :mod:`protocol.e2e` keeps the E2E session state, the
sender's alive counters (:class:`Transmitter`) and the receiver's checks (:class:`Receiver`, AUTOSAR
profile 2). This module re-exports them.

>>> db = load()
>>> tx = Transmitter(db)
>>> msg = tx.message("ThrustCmd", {"ThrustEnable": 1, "Step": 3, "ThrustPressure": 12.5,
...                                "GroupMask": 1})
>>> Receiver(db, names={"ThrustCmd"}).accept(msg).signals["ThrustPressure"]
12.5
"""

from __future__ import annotations

from protocol.dbc import (
    COUNTER_MODULO,
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    DBC_PATH,
    STEP16_MODULO,
    Decoded,
    MessageInfo,
    ProtocolDatabase,
    SignalValue,
    load,
    nearest_step,
    step16,
)
from protocol.e2e import DEFAULT_MAX_COUNTER_JUMP, Receiver, ReceiveStats, Transmitter

__all__ = [
    "COUNTER_MODULO",
    "COUNTER_SIGNAL",
    "CRC_SIGNAL",
    "DBC_PATH",
    "DEFAULT_MAX_COUNTER_JUMP",
    "STEP16_MODULO",
    "Decoded",
    "MessageInfo",
    "ProtocolDatabase",
    "ReceiveStats",
    "Receiver",
    "SignalValue",
    "Transmitter",
    "load",
    "nearest_step",
    "step16",
]
