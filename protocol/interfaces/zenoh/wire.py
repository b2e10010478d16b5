"""Wire format of the ``zenoh`` CAN interface: zenoh keys and the frame payload.

Keys: a bus publishes its frames on ``shield_hil/can/<channel>/<node>/<zid>`` and subscribes to
``shield_hil/can/<channel>/**``. On a mesh the bench made, the hub's access control lets only the
session authenticated as ``<node>`` publish under ``.../<node>/**`` and passes on to the other
sessions only keys of one plain role chunk, so the receiver learns the sender from the key
(:func:`sender_of`; any other key is foreign, see ``binding.py``). The payload is one frame
(:func:`encode_frame`, version 1) or several frames of one sender in send order
(:func:`encode_frames`, version 2: the frames a node sends in answer to one frame go out as one
zenoh sample).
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
#: a batch: version, frame count; then per frame: flags, arbitration id, dlc, data length,
#: sender timestamp (epoch s), and the data bytes.
_BATCH: Final = struct.Struct("<BB")
_ITEM: Final = struct.Struct("<BIBBd")
_BATCH_VERSION: Final = 2
#: frames one batch payload holds at most (the count is one byte)
BATCH_MAX: Final = 255
_F_EXTENDED, _F_REMOTE, _F_ERROR, _F_FD, _F_BRS, _F_ESI = (1 << i for i in range(6))


def channel_key(channel: str) -> str:
    """The key under which every frame of ``channel`` is published."""
    return f"{KEY_PREFIX}/{channel}"


def sender_key(channel: str, node: str, zid: str) -> str:
    """The key a bus of node ``node`` (session ``zid``) publishes its frames on."""
    return f"{KEY_PREFIX}/{channel}/{node}/{zid}"


def sender_of(key: str, channel: str) -> tuple[str, str] | None:
    """``(node, zid)`` when ``key`` is literally a sender key of ``channel``
    (``shield_hil/can/<channel>/<node>/<zid>``, both names plain chunks); None for anything
    else: a wildcard chunk (``*``, ``$*``, ``**``), another channel, more or fewer chunks."""
    prefix = f"{KEY_PREFIX}/{channel}/"
    if not key.startswith(prefix):
        return None
    node, sep, zid = key[len(prefix) :].partition("/")
    if not sep or not NAME_RE.fullmatch(node) or not NAME_RE.fullmatch(zid):
        return None
    return node, zid


def _flags(msg: can.Message) -> int:
    return (
        (_F_EXTENDED if msg.is_extended_id else 0)
        | (_F_REMOTE if msg.is_remote_frame else 0)
        | (_F_ERROR if msg.is_error_frame else 0)
        | (_F_FD if msg.is_fd else 0)
        | (_F_BRS if msg.bitrate_switch else 0)
        | (_F_ESI if msg.error_state_indicator else 0)
    )


def encode_frame(msg: can.Message, timestamp: float) -> bytes:
    """Encode ``msg`` (with the sender's ``timestamp``, epoch seconds) into a wire payload."""
    return _HEADER.pack(_VERSION, _flags(msg), msg.arbitration_id, msg.dlc, timestamp) + bytes(
        msg.data
    )


def encode_frames(msgs: list[can.Message], timestamp: float) -> bytes:
    """Encode up to :data:`BATCH_MAX` frames, in this order, into one batch payload; each
    carries the sender's ``timestamp`` (epoch seconds)."""
    if not 0 < len(msgs) <= BATCH_MAX:
        raise BusError(f"a zenoh CAN batch holds 1 to {BATCH_MAX} frames, not {len(msgs)}")
    parts = [_BATCH.pack(_BATCH_VERSION, len(msgs))]
    pack = _ITEM.pack
    for msg in msgs:
        data = bytes(msg.data)
        parts.append(pack(_flags(msg), msg.arbitration_id, msg.dlc, len(data), timestamp))
        parts.append(data)
    return b"".join(parts)


def frame_id(payload: bytes) -> tuple[int, bool] | None:
    """``(arbitration id, extended)`` of a one-frame payload without decoding it (None if
    malformed or a batch)."""
    if len(payload) < _HEADER.size or payload[0] != _VERSION:
        return None
    return _ID.unpack_from(payload, 2)[0], bool(payload[1] & _F_EXTENDED)


def frame_ids(payload: bytes) -> list[tuple[int, bool]] | None:
    """``(arbitration id, extended)`` of every frame of a payload, one frame or a batch, without
    decoding it (None if malformed)."""
    if not is_batch(payload):
        ident = frame_id(payload)
        return None if ident is None else [ident]
    try:
        items = _batch_items(payload)
    except BusError:
        return None
    return [(arbitration_id, bool(flags & _F_EXTENDED)) for flags, arbitration_id, *_ in items]


def is_batch(payload: bytes) -> bool:
    """The payload is a batch (:func:`encode_frames`)."""
    return len(payload) >= _BATCH.size and payload[0] == _BATCH_VERSION


def decode_frames(payload: bytes, channel: str) -> list[can.Message]:
    """Every frame of a payload, one frame or a batch, in send order.

    :raises BusError: if the payload is malformed or of an unknown format version.
    """
    if not is_batch(payload):
        return [decode_frame(payload, channel)]
    return [_message(*item, channel) for item in _batch_items(payload)]


def _batch_items(payload: bytes) -> list[tuple[int, int, int, float, bytes]]:
    """(flags, arbitration id, dlc, timestamp, data) of every frame of a batch, in send order.

    :raises BusError: the batch ends inside a frame, has bytes after its last one, or is empty.
    """
    count = payload[1]
    out: list[tuple[int, int, int, float, bytes]] = []
    at, end, size, unpack = _BATCH.size, len(payload), _ITEM.size, _ITEM.unpack_from
    for _ in range(count):
        if at + size > end:
            raise BusError(f"zenoh CAN batch of {end} bytes ends inside frame {len(out) + 1}")
        flags, arbitration_id, dlc, length, timestamp = unpack(payload, at)
        at += size
        if at + length > end:
            raise BusError(f"zenoh CAN batch of {end} bytes ends inside frame {len(out) + 1}")
        out.append((flags, arbitration_id, dlc, timestamp, payload[at : at + length]))
        at += length
    if at != end or not out:
        raise BusError(f"zenoh CAN batch: {end - at} bytes after its {count} frames")
    return out


def decode_frame(payload: bytes, channel: str) -> can.Message:
    """Decode a wire payload into a received :class:`can.Message` on ``channel``.

    :raises BusError: if the payload is not a frame of this format version.
    """
    if len(payload) < _HEADER.size:
        raise BusError(f"zenoh CAN payload of {len(payload)} bytes; expected >= {_HEADER.size}")
    version, flags, arbitration_id, dlc, timestamp = _HEADER.unpack_from(payload)
    if version != _VERSION:
        raise BusError(
            f"zenoh CAN payload version {version}; this bus speaks {_VERSION} and {_BATCH_VERSION}"
        )
    return _message(flags, arbitration_id, dlc, timestamp, payload[_HEADER.size :], channel)


def _message(
    flags: int, arbitration_id: int, dlc: int, timestamp: float, data: bytes, channel: str
) -> can.Message:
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
        data=data,
        channel=channel,
        is_rx=True,
        check=False,
    )
