"""Wire format of the ``zenoh`` CAN interface: zenoh keys and the frame payload.

Keys: a bus publishes its frames on ``shield_hil/can/<channel>/<node>/<zid>`` and subscribes to
``shield_hil/can/<channel>/**``. On a mesh the bench made, the hub's access control lets only the
session authenticated as ``<node>`` publish under ``.../<node>/**``, so the receiver learns the
sender from the key (see ``binding.py``). The payload is :func:`encode_frame`.
"""

from __future__ import annotations

import re
import struct
from typing import Final

import can

from protocol.errors import BusError

KEY_PREFIX: Final = "shield_hil/can"
#: liveliness token per bus: ``<PRESENCE_PREFIX>/<channel>/<zid>``
PRESENCE_PREFIX: Final = "shield_hil/bus"
#: queryable per bus answering the zids it sees: ``<ROSTER_PREFIX>/<channel>/<zid>``
ROSTER_PREFIX: Final = "shield_hil/roster"
NAME_RE: Final = re.compile(r"^[A-Za-z0-9_.\-]+$")

#: version, flags, arbitration id, dlc, sender timestamp (epoch s); the data bytes follow.
_HEADER: Final = struct.Struct("<BBIBd")
_ID: Final = struct.Struct("<I")
_VERSION: Final = 1
_F_EXTENDED, _F_REMOTE, _F_ERROR, _F_FD, _F_BRS, _F_ESI = (1 << i for i in range(6))


def channel_key(channel: str) -> str:
    """The key under which every frame of ``channel`` is published."""
    return f"{KEY_PREFIX}/{channel}"


def sender_key(channel: str, node: str, zid: str) -> str:
    """The key a bus of node ``node`` (session ``zid``) publishes its frames on."""
    return f"{KEY_PREFIX}/{channel}/{node}/{zid}"


def sender_of(key: str, channel: str) -> tuple[str, str]:
    """``(node, zid)`` from a frame key of ``channel`` (``("?", "?")`` for a foreign layout)."""
    rest = key[len(KEY_PREFIX) + len(channel) + 2 :]
    node, _, zid = rest.partition("/")
    return (node or "?", zid or "?")


def encode_frame(msg: can.Message, timestamp: float) -> bytes:
    """Encode ``msg`` (with the sender's ``timestamp``, epoch seconds) into a wire payload."""
    flags = (
        (_F_EXTENDED if msg.is_extended_id else 0)
        | (_F_REMOTE if msg.is_remote_frame else 0)
        | (_F_ERROR if msg.is_error_frame else 0)
        | (_F_FD if msg.is_fd else 0)
        | (_F_BRS if msg.bitrate_switch else 0)
        | (_F_ESI if msg.error_state_indicator else 0)
    )
    return _HEADER.pack(_VERSION, flags, msg.arbitration_id, msg.dlc, timestamp) + bytes(msg.data)


def frame_id(payload: bytes) -> tuple[int, bool] | None:
    """``(arbitration id, extended)`` of a payload without decoding it (None if malformed)."""
    if len(payload) < _HEADER.size or payload[0] != _VERSION:
        return None
    return _ID.unpack_from(payload, 2)[0], bool(payload[1] & _F_EXTENDED)


def decode_frame(payload: bytes, channel: str) -> can.Message:
    """Decode a wire payload into a received :class:`can.Message` on ``channel``.

    :raises BusError: if the payload is not a frame of this format version.
    """
    if len(payload) < _HEADER.size:
        raise BusError(f"zenoh CAN payload of {len(payload)} bytes; expected >= {_HEADER.size}")
    version, flags, arbitration_id, dlc, timestamp = _HEADER.unpack_from(payload)
    if version != _VERSION:
        raise BusError(f"zenoh CAN payload version {version}; this bus speaks {_VERSION}")
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arbitration_id,
        is_extended_id=bool(flags & _F_EXTENDED),
        is_remote_frame=bool(flags & _F_REMOTE),
        is_error_frame=bool(flags & _F_ERROR),
        is_fd=bool(flags & _F_FD),
        bitrate_switch=bool(flags & _F_BRS),
        error_state_indicator=bool(flags & _F_ESI),
        dlc=dlc,
        data=payload[_HEADER.size :],
        channel=channel,
        is_rx=True,
        check=False,
    )
