"""Options of the ``zenoh`` CAN interface and the network policy: loopback only, no scouting.

Every zenoh configuration the project opens is made by :func:`build_config`: multicast scouting
and gossip are always off (a session dials only the endpoints it was given, never an address a
peer advertised), the link protocols are limited to ones that stay on this host unless
``allow_remote``, and every configured endpoint passes :func:`check_endpoints`.
"""

from __future__ import annotations

import ipaddress
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final

import zenoh

from protocol.errors import ConfigError

_LOCAL_HOSTS: Final = frozenset({"localhost", "ip6-localhost"})
#: protocols without a host part that stay on this host (vsock reaches VMs: not local)
_LOCAL_NO_HOST_PROTOCOLS: Final = frozenset({"unixsock-stream"})
#: link protocols a session may use when it must stay on this host
LOCAL_PROTOCOLS: Final = ("tcp", "tls", "unixsock-stream")
RETRY: Final = {"period_init_ms": 100, "period_max_ms": 250, "period_increase_factor": 2}
#: the keys of zenoh's low-latency unicast transport (bus option ``lowlatency``): a send is
#: written to the link by the sending thread, a received message handed on by the reading one,
#: with no transmit queue and no transmit thread in between. It needs QoS off (zenoh refuses
#: it otherwise); both sides of a link must ask for it, else the link opens without it.
LOWLATENCY: Final = {"transport/unicast/lowlatency": True, "transport/unicast/qos/enabled": False}


def parse_bool(value: object, key: str) -> bool:
    """Accept a bool, 0/1, or the strings true/false/yes/no/on/off/1/0 (python-can CLI passes
    strings); raise ConfigError otherwise."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ("true", "yes", "on", "1"):
            return True
        if text in ("false", "no", "off", "0"):
            return False
    raise ConfigError(f"zenoh bus option {key}={value!r}: expected true or false")


def parse_number(value: object, key: str, lo: float, hi: float) -> float:
    """A number in ``[lo, hi]`` (strings accepted); ConfigError naming the range otherwise."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        number = float("nan")
    if not lo <= number <= hi:
        raise ConfigError(f"zenoh bus option {key}={value!r}: expected {lo:g}..{hi:g}")
    return number


_INTEGER = re.compile(r"[+-]?[0-9]+")


def parse_int(value: object, key: str, lo: int, hi: int) -> int:
    """An integer in ``[lo, hi]`` (a string of one, or a float with no fraction, accepted);
    ConfigError naming the range otherwise (1.5 is refused, not truncated)."""
    number: int | None = None
    if isinstance(value, int) and not isinstance(value, bool):
        number = value
    elif isinstance(value, float) and value.is_integer():
        number = int(value)
    elif isinstance(value, str) and _INTEGER.fullmatch(value.strip()):
        number = int(value)
    if number is None or not lo <= number <= hi:
        raise ConfigError(f"zenoh bus option {key}={value!r}: expected an integer {lo}..{hi}")
    return number


def parse_endpoints(value: object, key: str) -> list[str]:
    """A comma-separated string (or a sequence) of zenoh endpoints; "" / "none" -> []."""
    if value is None:
        return []
    if isinstance(value, str):
        items = [] if value.strip().lower() in ("", "none") else value.split(",")
    elif isinstance(value, Sequence):
        items = [str(item) for item in value]
    else:
        raise ConfigError(f"zenoh bus option {key}={value!r}: expected 'proto/host:port[,...]'")
    endpoints = [item.strip() for item in items if item.strip()]
    for endpoint in endpoints:
        if "/" not in endpoint:
            raise ConfigError(
                f"zenoh bus option {key}: endpoint {endpoint!r} is not 'proto/address', "
                "e.g. 'tcp/127.0.0.1:7458'"
            )
        check_port(endpoint, key)
    return endpoints


#: link protocols whose address is ``host:port``
_PORT_PROTOCOLS: Final = frozenset({"tcp", "udp", "tls", "quic", "ws"})


def check_port(endpoint: str, key: str) -> None:
    """The port of a ``host:port`` endpoint: an integer in 1..65535 (``listen``: 0 too, a free
    port the system picks).

    :raises ConfigError: no port, or one out of range (zenoh would retry it until it times out).
    """
    proto, _, rest = endpoint.partition("/")
    if proto not in _PORT_PROTOCOLS:
        return
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    port = address.rsplit("]", 1)[-1].rpartition(":")[2] if ":" in address else ""
    lowest = 0 if key == "listen" else 1
    if not port.isdigit() or not lowest <= int(port) <= 65535:
        raise ConfigError(
            f"zenoh bus option {key}: endpoint {endpoint!r} has port {port or 'none'!r}; "
            f"valid: an integer {lowest}..65535, e.g. 'tcp/127.0.0.1:7458'"
        )


def endpoint_host(endpoint: str) -> str | None:
    """The host part of a zenoh endpoint ``proto/host:port[?meta][#cfg]`` (None if it has none)."""
    proto, _, rest = endpoint.partition("/")
    if proto in _LOCAL_NO_HOST_PROTOCOLS:
        return None
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if address.startswith("["):
        return address[1 : address.find("]")] if "]" in address else address[1:]
    return address.rsplit(":", 1)[0] if ":" in address else address


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when ``endpoint`` stays on this host (127.0.0.0/8, ::1, localhost, unix sockets)."""
    proto = endpoint.partition("/")[0]
    if proto not in LOCAL_PROTOCOLS:
        return False  # vsock, serial, unixpipe ...: not a loopback IP socket we can check
    host = endpoint_host(endpoint)
    if host is None:
        return True
    if host.lower() in _LOCAL_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_endpoints(endpoints: Sequence[str], key: str, allow_remote: bool) -> None:
    """Enforce the loopback-only policy unless ``allow_remote``.

    :raises ConfigError: naming the first endpoint that leaves this host.
    """
    if allow_remote:
        return
    for endpoint in endpoints:
        if not is_loopback_endpoint(endpoint):
            raise ConfigError(
                f"zenoh bus {key} endpoint {endpoint!r} is not on loopback "
                f"(127.0.0.1, localhost, [::1] over {', '.join(LOCAL_PROTOCOLS)}); pass "
                "allow_remote=true (python-can CLI: --bus-kwargs allow_remote=true) to reach "
                "another host, preferably over tls/ with access control in a config= file"
            )


@dataclass(frozen=True)
class Auth:
    """zenoh user/password authentication of one session.

    ``user``/``password`` are presented to whoever this session connects to; a session that
    accepts connections checks them against ``dictionary_file`` (``user:password`` lines).
    """

    user: str | None = None
    password: str | None = None
    dictionary_file: str | None = None

    def as_json(self) -> dict[str, str]:
        out = {
            "user": self.user,
            "password": self.password,
            "dictionary_file": self.dictionary_file,
        }
        return {key: value for key, value in out.items() if value is not None}


def endpoints_from_config(cfg: zenoh.Config, key: str, mode: str) -> list[str]:
    raw = json.loads(cfg.get_json(key))
    if isinstance(raw, dict):  # mode-dependent form {"router": [...], "peer": [...], ...}
        raw = raw.get(mode, [])
    return [str(item) for item in raw or []]


_RUST_SOURCE = re.compile(r"\s+at \S+\.rs:\d+\.?(?=\s|$)")  # zenoh's own source locations
_PARSE_AT = re.compile(r"-->\s*(\d+:\d+)")  # json5's "--> line:column"
#: serde's "Message { msg: "...", location: Some(Location { line: L, column: C }) }"
_SERDE = re.compile(r'msg: "(.*?)", location: Some\(Location \{ line: (\d+), column: (\d+)')


def zenoh_error_line(exc: BaseException) -> str:
    """One line of a zenoh configuration error: its message and, for a syntax error, where in
    the file (zenoh gives a multi-line excerpt and the location in its own Rust source)."""
    raw = _RUST_SOURCE.sub("", str(exc))
    serde = _SERDE.search(raw)
    if serde is not None:
        message = serde.group(1).replace('\\"', '"').replace("\\n", " ")
        return f"{message} (at line:column {serde.group(2)}:{serde.group(3)})"
    text = raw.replace("\\n", "\n")
    lines = [line.strip(" |") for line in text.splitlines() if line.strip(" |^-")]
    reason = next((line[1:].strip() for line in lines if line.startswith("=")), None)
    where = _PARSE_AT.search(text)
    if reason is not None and where is not None:
        return f"syntax error at line:column {where.group(1)}: {reason}"
    return " ".join(lines) or type(exc).__name__


def load_file(config_path: str) -> zenoh.Config:
    try:
        return zenoh.Config.from_file(config_path)
    except zenoh.ZError as exc:
        raise ConfigError(
            f"zenoh bus option config={config_path!r}: {zenoh_error_line(exc)}"
        ) from exc


def _insert(cfg: zenoh.Config, key: str, value: object) -> None:
    cfg.insert_json5(key, json.dumps(value))


def build_config(
    *,
    mode: str,
    listen: Sequence[str],
    connect: Sequence[str],
    config_path: str | None,
    allow_remote: bool = False,
    auth: Auth | None = None,
    access_control: Mapping[str, object] | None = None,
    lowlatency: bool = False,
) -> zenoh.Config:
    """A zenoh configuration: the user's file (if any) with our safety keys applied on top
    (and, with ``lowlatency``, the keys of :data:`LOWLATENCY`)."""
    cfg = load_file(config_path) if config_path else zenoh.Config()
    _insert(cfg, "mode", mode)
    _insert(cfg, "scouting/multicast/enabled", False)  # never, whatever the file says
    _insert(cfg, "scouting/gossip/enabled", False)  # dial only what we were told to
    _insert(cfg, "scouting/delay", 0)  # nothing to scout for: a router opened 500 ms later
    if not allow_remote:
        _insert(cfg, "transport/link/protocols", list(LOCAL_PROTOCOLS))
    _insert(cfg, "listen/endpoints", list(listen))
    _insert(cfg, "connect/endpoints", list(connect))
    # clients of a hub that went away reconnect to its successor quickly
    _insert(cfg, "connect/retry", RETRY)
    if auth is not None:
        _insert(cfg, "transport/auth/usrpwd", auth.as_json())
    if access_control is not None:
        _insert(cfg, "access_control", dict(access_control))
    if lowlatency:
        for key, value in LOWLATENCY.items():
            _insert(cfg, key, value)
    return cfg
