"""``protocol.zenoh_bus:ZenohBus``, the name the ``can.interface`` entry point gives; the
interface lives in :mod:`protocol.interfaces.zenoh`."""

from protocol.interfaces.zenoh.bus import DEFAULT_CHANNEL, MODES, ZenohBus
from protocol.interfaces.zenoh.config import (
    build_config,
    check_endpoints,
    is_loopback_endpoint,
    parse_endpoints,
)
from protocol.interfaces.zenoh.wire import (
    KEY_PREFIX,
    PRESENCE_PREFIX,
    ROSTER_PREFIX,
    decode_frame,
    encode_frame,
)

__all__ = [
    "DEFAULT_CHANNEL",
    "KEY_PREFIX",
    "MODES",
    "PRESENCE_PREFIX",
    "ROSTER_PREFIX",
    "ZenohBus",
    "build_config",
    "check_endpoints",
    "decode_frame",
    "encode_frame",
    "is_loopback_endpoint",
    "parse_endpoints",
]
