"""python-can interface ``zenoh``: CAN frames between processes (and hosts) over Eclipse Zenoh.

One responsibility: carry :class:`can.Message` frames of one logical CAN channel between every
:class:`ZenohBus` open on that channel, reliably and in order, with safe network defaults.

Registered as python-can interface ``zenoh`` (``pyproject.toml`` entry point), so
``can.Bus(interface="zenoh", channel="rig1")`` and ``python -m can.logger -i zenoh -c rig1`` work.

Wire format: one zenoh key per channel, ``shield_hil/can/<channel>``; one publisher per bus
(express, congestion control BLOCK, priority REAL_TIME); the payload is :func:`encode_frame`.

Topology (see ``docs/zenoh-bus.md``): every bus is a zenoh *peer* that connects to a well-known
loopback *rendezvous* endpoint (default ``tcp/127.0.0.1:7458``). The first bus to come up also
listens there; every other bus listens on an ephemeral loopback port. Zenoh gossip then tells each
peer about the others, so the peers form a full mesh (zenoh peers do not forward for each other).
When the rendezvous holder leaves, the mesh survives; the next bus to open claims the endpoint and
the survivors reconnect to it (they keep retrying it).
"""

from __future__ import annotations

import atexit
import ipaddress
import json
import logging
import queue
import re
import struct
import threading
import time
import weakref
from collections.abc import Sequence
from typing import Any, Final

import can
import zenoh

from protocol.errors import BusError, ConfigError

LOG = logging.getLogger(__name__)

DEFAULT_CHANNEL: Final = "shield_hil"
KEY_PREFIX: Final = "shield_hil/can"
#: liveliness token per bus: ``<PRESENCE_PREFIX>/<channel>/<zid>``
PRESENCE_PREFIX: Final = "shield_hil/bus"
#: queryable per bus answering the zids it sees: ``<ROSTER_PREFIX>/<channel>/<zid>``
ROSTER_PREFIX: Final = "shield_hil/roster"
#: at open, wait at most this long to be connected to every bus the others already see
MESH_SETTLE_TIMEOUT_S: Final = 2.0
#: at shutdown, wait at most this long for sends still inside zenoh
SHUTDOWN_SEND_WAIT_S: Final = 2.0
DEFAULT_PORT: Final = 7458
DEFAULT_ENDPOINT: Final = f"tcp/127.0.0.1:{DEFAULT_PORT}"
MODES: Final = ("peer", "client", "router")
#: Options python-can itself injects (``can.cli``, ``can.rc``, config files); meaningless on zenoh.
_IGNORED_PYTHON_CAN_KEYS: Final = frozenset(
    {"single_handle", "bitrate", "fd", "data_bitrate", "timing", "state", "auto_reset"}
)
_CHANNEL_RE: Final = re.compile(r"^[A-Za-z0-9_.\-]+$")
_LOCAL_HOSTS: Final = frozenset({"localhost", "ip6-localhost"})
_NO_HOST_PROTOCOLS: Final = frozenset({"unixsock-stream", "unixpipe", "vsock"})

# ---------------------------------------------------------------------------------------------
# frame encoding

#: version, flags, arbitration id, dlc, sender timestamp (epoch s); the data bytes follow.
_HEADER: Final = struct.Struct("<BBIBd")
_VERSION: Final = 1
_F_EXTENDED, _F_REMOTE, _F_ERROR, _F_FD, _F_BRS, _F_ESI = (1 << i for i in range(6))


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


# ---------------------------------------------------------------------------------------------
# option parsing and the network policy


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
    return endpoints


def endpoint_host(endpoint: str) -> str | None:
    """The host part of a zenoh endpoint ``proto/host:port[?meta][#cfg]`` (None if it has none)."""
    proto, _, rest = endpoint.partition("/")
    if proto in _NO_HOST_PROTOCOLS:
        return None
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if address.startswith("["):
        return address[1 : address.find("]")] if "]" in address else address[1:]
    return address.rsplit(":", 1)[0] if ":" in address else address


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when ``endpoint`` stays on this host (127.0.0.0/8, ::1, localhost, unix sockets)."""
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
                "(127.0.0.1, localhost, [::1]); pass allow_remote=true (python-can CLI: "
                "--bus-kwargs allow_remote=true) to reach another host, preferably over tls/ "
                "with access control in a config= file"
            )


def _endpoints_from_config(cfg: zenoh.Config, key: str, mode: str) -> list[str]:
    raw = json.loads(cfg.get_json(key))
    if isinstance(raw, dict):  # mode-dependent form {"router": [...], "peer": [...], ...}
        raw = raw.get(mode, [])
    return [str(item) for item in raw or []]


def _insert(cfg: zenoh.Config, key: str, value: object) -> None:
    cfg.insert_json5(key, json.dumps(value))


def build_config(
    *,
    mode: str,
    listen: Sequence[str],
    connect: Sequence[str],
    config_path: str | None,
) -> zenoh.Config:
    """A zenoh configuration: the user's file (if any) with our safety keys applied on top."""
    try:
        cfg = zenoh.Config.from_file(config_path) if config_path else zenoh.Config()
    except zenoh.ZError as exc:
        raise ConfigError(f"zenoh bus option config={config_path!r}: {exc}") from exc
    _insert(cfg, "mode", mode)
    _insert(cfg, "scouting/multicast/enabled", False)  # never, whatever the file says
    _insert(cfg, "listen/endpoints", list(listen))
    _insert(cfg, "connect/endpoints", list(connect))
    # Survivors of a rendezvous holder that left must find its successor quickly.
    _insert(
        cfg,
        "connect/retry",
        {"period_init_ms": 100, "period_max_ms": 250, "period_increase_factor": 2},
    )
    return cfg


# ---------------------------------------------------------------------------------------------
# the bus

_OPEN_BUSES: weakref.WeakSet[ZenohBus] = weakref.WeakSet()


@atexit.register
def _shutdown_open_buses() -> None:
    """Close sessions a script forgot, before the interpreter tears down (never hang exit)."""
    for bus in list(_OPEN_BUSES):
        try:
            bus.shutdown()
        except Exception:  # pragma: no cover - best effort at exit
            LOG.debug("shutdown at exit failed", exc_info=True)


class ZenohBus(can.BusABC):
    """A CAN channel carried over Eclipse Zenoh (python-can interface ``zenoh``).

    Every ``ZenohBus`` on the same ``channel`` that can reach the others sees every frame the
    others send, in send order per sender, with nothing dropped (congestion control BLOCK).
    ``msg.timestamp`` of a received frame is the **sender's** ``time.time()`` taken in
    :meth:`send` (like python-can's ``virtual`` bus; compare clocks across hosts with care);
    the original ``msg.timestamp`` passed to :meth:`send` is not transmitted.

    :param channel: logical CAN channel name (``[A-Za-z0-9_.-]+``); zenoh key
        ``shield_hil/can/<channel>``.
    :param receive_own_messages: also receive the frames this bus sends (echoed locally,
        ``is_rx=False``).
    :param connect: endpoint(s) to connect to, comma-separated; default ``tcp/127.0.0.1:7458``
        (the rendezvous); ``"none"`` for no connection.
    :param listen: endpoint(s) to listen on, comma-separated. Default ``"auto"``: a peer claims
        the first loopback ``connect`` endpoint if it is free, else listens on
        ``tcp/127.0.0.1:0``; a router claims it or fails; a client listens nowhere.
        ``"none"`` for no listener.
    :param mode: zenoh mode, ``"peer"`` (default), ``"client"`` (needs a listening peer or router;
        retried for ``open_timeout_s``) or ``"router"``.
    :param config: path of a zenoh JSON5 config file (TLS, access control, ...). Its endpoints
        are used when ``connect`` / ``listen`` are not given; multicast scouting is forced off
        and the loopback policy still applies.
    :param allow_remote: permit endpoints off loopback (default False -> ConfigError).
    :param open_timeout_s: how long a client retries to reach its router/peer at open.
    :param can_filters: python-can software filters (applied by ``BusABC.recv``).
    :raises ConfigError: a bad option, or an endpoint off loopback without ``allow_remote``.
    :raises BusError: the zenoh session could not be opened.
    """

    def __init__(
        self,
        channel: object = DEFAULT_CHANNEL,
        *,
        receive_own_messages: object = False,
        connect: object = None,
        listen: object = "auto",
        mode: object = "peer",
        config: object = None,
        allow_remote: object = False,
        open_timeout_s: object = 5.0,
        can_filters: can.typechecking.CanFilters | None = None,
        **kwargs: Any,
    ) -> None:
        unknown = sorted(set(kwargs) - _IGNORED_PYTHON_CAN_KEYS)
        if unknown:
            raise ConfigError(
                f"zenoh bus: unknown option(s) {unknown}; valid: receive_own_messages, connect, "
                "listen, mode, config, allow_remote, open_timeout_s, can_filters"
            )
        self._session: zenoh.Session | None = None
        # sends in flight inside zenoh; shutdown waits for them (see shutdown)
        self._in_flight = 0
        self._send_cv = threading.Condition()
        channel_name = DEFAULT_CHANNEL if channel is None else str(channel)
        if not _CHANNEL_RE.match(channel_name):
            raise ConfigError(
                f"zenoh bus channel {channel_name!r}: use letters, digits, '_', '.', '-' only"
            )
        mode_name = str(mode).strip().lower()
        if mode_name not in MODES:
            raise ConfigError(f"zenoh bus option mode={mode!r}: expected one of {list(MODES)}")
        self._receive_own = parse_bool(receive_own_messages, "receive_own_messages")
        remote_ok = parse_bool(allow_remote, "allow_remote")
        try:
            timeout_s = float(open_timeout_s)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            timeout_s = -1.0
        if not 0.0 <= timeout_s <= 600.0:
            raise ConfigError(f"zenoh bus option open_timeout_s={open_timeout_s!r}: 0..600 s")
        config_path = None if config in (None, "", "none") else str(config)

        connect_eps, listen_eps, auto_listen = self._resolve_endpoints(
            connect, listen, mode_name, config_path
        )
        check_endpoints(connect_eps, "connect", remote_ok)
        check_endpoints(listen_eps, "listen", remote_ok)

        self.channel_name = channel_name
        self.key = f"{KEY_PREFIX}/{channel_name}"
        self.mode = mode_name
        self._rx: queue.SimpleQueue[bytes | can.Message] = queue.SimpleQueue()
        self._session, self.listen_endpoints = self._open_session(
            mode_name, connect_eps, listen_eps, auto_listen, config_path, timeout_s
        )
        self.connect_endpoints = [ep for ep in connect_eps if ep not in self.listen_endpoints]
        self.zid = str(self._session.zid())
        self._live: set[str] = set()
        self._live_changed = threading.Condition()
        try:
            self._publisher = self._session.declare_publisher(
                self.key,
                express=True,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.REAL_TIME,
                allowed_destination=zenoh.Locality.REMOTE,
            )
            # indirect=False: run callbacks in zenoh's own thread, so no non-daemon Python
            # thread keeps the interpreter from exiting (zenoh-python issue 434).
            self._subscriber = self._session.declare_subscriber(
                self.key,
                zenoh.handlers.Callback(self._on_sample, indirect=False),
                allowed_origin=zenoh.Locality.REMOTE,
            )
            presence = f"{PRESENCE_PREFIX}/{channel_name}"
            self._presence_sub = self._session.liveliness().declare_subscriber(
                f"{presence}/*",
                zenoh.handlers.Callback(self._on_presence, indirect=False),
                history=True,
            )
            self._roster = self._session.declare_queryable(
                f"{ROSTER_PREFIX}/{channel_name}/{self.zid}",
                zenoh.handlers.Callback(self._on_roster_query, indirect=False),
            )
            # declared after the subscriber: whoever sees the token can already reach it
            self._token = self._session.liveliness().declare_token(f"{presence}/{self.zid}")
        except zenoh.ZError as exc:
            self._session.close()
            raise BusError(f"zenoh bus {self.key}: cannot declare its entities: {exc}") from exc
        self._settle_mesh(MESH_SETTLE_TIMEOUT_S)
        self.channel_info = (
            f"zenoh {self.mode} {self.key} listen={','.join(self.listen_endpoints) or '-'} "
            f"connect={','.join(self.connect_endpoints) or '-'}"
        )
        _OPEN_BUSES.add(self)
        super().__init__(channel=channel_name, can_filters=can_filters, **kwargs)

    # -- opening ------------------------------------------------------------------------------

    @staticmethod
    def _resolve_endpoints(
        connect: object, listen: object, mode: str, config_path: str | None
    ) -> tuple[list[str], list[str], bool]:
        """(connect endpoints, explicit listen endpoints, whether to auto-pick the listener).

        Explicit options win; then the config file's endpoints (if it sets any); then defaults.
        """
        file_connect: list[str] = []
        file_listen: list[str] = []
        if config_path:
            try:
                file_cfg = zenoh.Config.from_file(config_path)
            except zenoh.ZError as exc:
                raise ConfigError(f"zenoh bus option config={config_path!r}: {exc}") from exc
            default_cfg = zenoh.Config()
            for key, found in (
                ("connect/endpoints", file_connect),
                ("listen/endpoints", file_listen),
            ):
                eps = _endpoints_from_config(file_cfg, key, mode)
                if eps != _endpoints_from_config(default_cfg, key, mode):
                    found.extend(eps)
        if connect is None:
            connect_eps = file_connect or [DEFAULT_ENDPOINT]
        else:
            connect_eps = parse_endpoints(connect, "connect")
        auto_listen = isinstance(listen, str) and listen.strip().lower() == "auto"
        if auto_listen and file_listen:
            listen_eps, auto_listen = file_listen, False
        else:
            listen_eps = [] if auto_listen else parse_endpoints(listen, "listen")
        if mode == "client" and listen_eps:
            raise ConfigError("zenoh bus: mode=client cannot listen; drop listen= or use peer")
        if mode == "client" and not connect_eps:
            raise ConfigError("zenoh bus: mode=client needs a connect= endpoint")
        return connect_eps, listen_eps, auto_listen and mode != "client"

    def _open_session(
        self,
        mode: str,
        connect_eps: list[str],
        listen_eps: list[str],
        auto_listen: bool,
        config_path: str | None,
        timeout_s: float,
    ) -> tuple[zenoh.Session, list[str]]:
        """Open the session; with auto listen, try to claim the rendezvous endpoint first."""
        candidates: list[list[str]] = [listen_eps]
        if auto_listen:
            claimable = [
                ep for ep in connect_eps if ep.startswith("tcp/") and is_loopback_endpoint(ep)
            ]
            candidates = [[claimable[0]]] if claimable else []
            if mode == "peer":
                candidates.append(["tcp/127.0.0.1:0"])
            elif not candidates:
                raise ConfigError("zenoh bus: mode=router needs listen= or a tcp connect= endpoint")
        last_error: Exception | None = None
        for listen_try in candidates:
            connect_try = [ep for ep in connect_eps if ep not in listen_try]
            cfg = build_config(
                mode=mode, listen=listen_try, connect=connect_try, config_path=config_path
            )
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    return zenoh.open(cfg), listen_try
                except zenoh.ZError as exc:
                    last_error = exc
                    if mode == "client" and time.monotonic() < deadline:
                        time.sleep(0.05)  # nobody listens yet: retry until open_timeout_s
                        cfg = build_config(
                            mode=mode, listen=listen_try, connect=connect_try,
                            config_path=config_path,
                        )
                        continue
                    break
            LOG.debug("zenoh open with listen=%s failed: %s", listen_try, last_error)
        raise BusError(
            f"zenoh bus ({mode}) could not open: listen={listen_eps or 'auto'} "
            f"connect={connect_eps}: {last_error}"
        )

    # -- presence: who else is on this channel --------------------------------------------------

    def _on_presence(self, sample: zenoh.Sample) -> None:
        zid = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._live_changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(zid)
            else:
                self._live.discard(zid)
            self._live_changed.notify_all()

    def _on_roster_query(self, query: zenoh.Query) -> None:
        with self._live_changed:
            roster = sorted(self._live | {self.zid})
        query.reply(f"{ROSTER_PREFIX}/{self.channel_name}/{self.zid}", json.dumps(roster))

    def _settle_mesh(self, timeout_s: float) -> None:
        """Wait until this bus is connected to every bus its first contacts already see.

        Gossip connects a new peer to the others a few ms after open; frames sent before that
        would miss them (a player sending at once, for example).
        """
        expected: set[str] = set()
        try:
            replies = self._session.get(  # type: ignore[union-attr]
                f"{ROSTER_PREFIX}/{self.channel_name}/*",
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=timeout_s,
            )
            for reply in replies:
                if reply.ok is not None:
                    expected.update(json.loads(reply.ok.payload.to_bytes()))
        except (zenoh.ZError, ValueError) as exc:
            LOG.debug("%s: roster query failed: %s", self.key, exc)
        expected.discard(self.zid)
        with self._live_changed:
            done = self._live_changed.wait_for(lambda: expected <= self._live, timeout_s)
            missing = expected - self._live
        if not done:
            LOG.info("%s: not yet connected to %d bus(es) after %.1f s: %s",
                     self.key, len(missing), timeout_s, sorted(missing))

    def peers(self) -> set[str]:
        """Zenoh ids of the other buses on this channel that this bus is connected to."""
        with self._live_changed:
            return set(self._live) - {self.zid}

    def wait_for_peers(self, count: int, timeout_s: float) -> bool:
        """Block until at least ``count`` other buses are on this channel (or ``timeout_s``)."""
        with self._live_changed:
            return self._live_changed.wait_for(
                lambda: len(self._live - {self.zid}) >= count, timeout_s
            )

    # -- python-can contract ------------------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._rx.put(sample.payload.to_bytes())

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._session is None:
            raise can.CanOperationError("zenoh bus is shut down")
        try:
            item = self._rx.get(timeout=timeout)
        except queue.Empty:
            return None, False
        if isinstance(item, can.Message):  # own frame echoed by send()
            return item, False
        try:
            return decode_frame(item, self.channel_name), False
        except BusError as exc:
            LOG.warning("%s: dropped a malformed frame: %s", self.key, exc)
            return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Publish ``msg``; stamps it with ``time.time()``. Blocks while zenoh's queue is full
        (congestion control BLOCK); ``timeout`` is not used."""
        stamp = time.time()
        payload = encode_frame(msg, stamp)
        with self._send_cv:
            if self._session is None:
                raise can.CanOperationError("zenoh bus is shut down")
            self._in_flight += 1
        try:
            self._publisher.put(payload)
        except zenoh.ZError as exc:
            raise can.CanOperationError(f"zenoh bus {self.key}: send failed: {exc}") from exc
        finally:
            with self._send_cv:
                self._in_flight -= 1
                self._send_cv.notify_all()
        if self._receive_own:
            echo = can.Message(
                timestamp=stamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                is_fd=msg.is_fd,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
                dlc=msg.dlc,
                data=bytes(msg.data),
                channel=self.channel_name,
                is_rx=False,
                check=False,
            )
            self._rx.put(echo)

    def shutdown(self) -> None:
        """Stop periodic tasks, undeclare and close the zenoh session. Idempotent."""
        super().shutdown()
        with self._send_cv:
            session, self._session = self._session, None
            # A thread still inside publisher.put() when the interpreter finalizes aborts the
            # process ("FATAL: exception not rethrown"); let in-flight sends finish first.
            self._send_cv.wait_for(lambda: self._in_flight == 0, SHUTDOWN_SEND_WAIT_S)
        if session is None:
            return
        _OPEN_BUSES.discard(self)
        for entity in ("_token", "_roster", "_presence_sub", "_subscriber", "_publisher"):
            try:
                getattr(self, entity).undeclare()
            except (zenoh.ZError, AttributeError):
                pass
        try:
            session.close()
        except zenoh.ZError as exc:  # pragma: no cover
            LOG.debug("zenoh session close failed: %s", exc)

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return [{"interface": "zenoh", "channel": DEFAULT_CHANNEL}]
