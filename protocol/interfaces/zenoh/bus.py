"""python-can interface ``zenoh``: CAN frames between processes (and hosts) over Eclipse Zenoh.

One responsibility: carry :class:`can.Message` frames of one logical CAN channel between every
:class:`ZenohBus` open on that channel, reliably and in order, with safe network defaults.

Topology (``docs/zenoh-bus.md``): one zenoh *router*, the hub, listens on loopback; every other
bus is a *client* of it. Gossip and scouting are off, so no session dials an address it was
not given. Without ``connect=`` the channel's private mesh is used (``mesh.py``): the bench's
hub, or an ad-hoc one the first bus makes; with ``connect=`` the first bus to bind that endpoint
is the hub and the others its clients (no authentication unless ``config=`` sets it).

This module is the :class:`can.BusABC`: options, the session's entities, send and shutdown.
Beyond python-can's contract, :meth:`ZenohBus.send_batch` puts several frames in one zenoh sample
(a node's answer to one frame), :meth:`ZenohBus.hold` / :meth:`ZenohBus.flush` gather the frames
sent in between into one, and :meth:`ZenohBus.pending` says whether ``recv`` would return at
once: a sample costs tens of microseconds of CPU on each side, a frame in it one. What
is received waits in an :class:`~protocol.interfaces.zenoh.inbox.Inbox` (bounded, sender-checked);
who else is on the channel is :class:`~protocol.interfaces.zenoh.presence.Presence`.

Length: one python-can bus class (its options, session, send paths and shutdown) reads best
whole; the inbox, the presence, the wire format and the session opener are modules of their own.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import threading
import time
import weakref
from collections.abc import Iterable
from typing import Any, Final

import can
import zenoh

from protocol.errors import BusError, ConfigError
from protocol.interfaces.zenoh import mesh as mesh_mod
from protocol.interfaces.zenoh.binding import SenderBinding
from protocol.interfaces.zenoh.config import (
    parse_bool,
    parse_int,
    parse_number,
    zenoh_error_line,
)
from protocol.interfaces.zenoh.inbox import Inbox
from protocol.interfaces.zenoh.presence import Presence
from protocol.interfaces.zenoh.session import Opener
from protocol.interfaces.zenoh.wire import (
    BATCH_MAX,
    NAME_RE,
    PRESENCE_PREFIX,
    ROSTER_PREFIX,
    channel_key,
    decode_frames,
    encode_frame,
    encode_frames,
    sender_key,
)

LOG = logging.getLogger(__name__)

DEFAULT_CHANNEL: Final = "shield_hil"
#: at open, wait at most this long to see every bus the others already see
MESH_SETTLE_TIMEOUT_S: Final = 2.0
#: at shutdown, wait at most this long for sends still inside zenoh
SHUTDOWN_SEND_WAIT_S: Final = 2.0
MODES: Final = ("auto", "client", "router")
_OPTIONS: Final = (
    "receive_own_messages",
    "connect",
    "listen",
    "mode",
    "config",
    "allow_remote",
    "open_timeout_s",
    "rx_queue_size",
    "node",
    "batch",
    "lowlatency",
    "can_filters",
)
#: Options python-can itself injects (``can.cli``, ``can.rc``, config files); meaningless here.
_IGNORED_PYTHON_CAN_KEYS: Final = frozenset(
    {"single_handle", "bitrate", "fd", "data_bitrate", "timing", "state", "auto_reset"}
)

#: a bus's zenoh entities, in the order they are undeclared
_ENTITIES: Final = ("_token", "_roster", "_presence_sub", "_subscriber", "_publisher")

_OPEN_BUSES: weakref.WeakSet[ZenohBus] = weakref.WeakSet()


def _shutdown_open_buses(hubs_only: bool = False) -> None:
    """Close sessions a script forgot, before the interpreter tears down (never hang exit)."""
    for bus in list(_OPEN_BUSES):
        if hubs_only and bus.mode != "router":
            continue
        try:
            bus.shutdown()
        except Exception:  # pragma: no cover - best effort at exit
            LOG.debug("shutdown at exit failed", exc_info=True)


atexit.register(_shutdown_open_buses)
# A hub's frame callback runs in a non-daemon Python thread of zenoh's, which the interpreter
# joins before atexit: a hub still open closes when threading shuts down, before that join.
_register_thread_exit = getattr(threading, "_register_atexit", None)
if _register_thread_exit is not None:
    _register_thread_exit(_shutdown_open_buses, hubs_only=True)


class ZenohBus(can.BusABC):
    """A CAN channel carried over Eclipse Zenoh (python-can interface ``zenoh``).

    Every ``ZenohBus`` on the same ``channel`` and mesh sees every frame the others send, in send
    order per sender, with nothing dropped by the transport (congestion control BLOCK).
    ``msg.timestamp`` of a received frame is the **sender's** ``time.time()`` in :meth:`send`.

    :param channel: logical CAN channel name (``[A-Za-z0-9_.-]+``).
    :param receive_own_messages: also receive the frames this bus sends (``is_rx=False``).
    :param connect: endpoint(s), comma-separated, of a mesh you run yourself; default: the
        channel's private mesh from the runtime directory (made if there is none).
    :param listen: with ``connect``: ``"auto"`` (claim the first loopback ``tcp/`` connect
        endpoint as the hub if it is free), ``"none"`` or explicit endpoints.
    :param mode: ``"auto"`` (hub or client as above), ``"client"`` or ``"router"``.
    :param config: a zenoh JSON5 file (TLS, access control, ...); multicast scouting and gossip
        are forced off and the loopback policy still applies.
    :param allow_remote: permit endpoints off loopback (default False -> ConfigError).
    :param open_timeout_s: how long a client retries to reach its hub at open (0..600 s).
    :param rx_queue_size: frames held for :meth:`recv`; beyond it new frames are shed and
        counted (:meth:`shed_frames`).
    :param node: the roster node this process plays (``rig``, ``controller``...): on a bench
        mesh that expects it as an external node, the bus joins with that node's credential.
    :param batch: ``False``: :meth:`send_batch` and :meth:`hold` send each frame as its own
        sample (as python-can's ``send`` alone would; a baseline for benchmarks).
    :param lowlatency: zenoh's low-latency transport on this session's links
        (:data:`~protocol.interfaces.zenoh.config.LOWLATENCY`: no transmit thread, no QoS, so
        ``express`` and the priority no longer apply); a link whose other side does not ask
        for it opens without it. The bench's realtime profile (``--rt``) sets it.
    :raises ConfigError: a bad option, or an endpoint off loopback without ``allow_remote``.
    :raises BusError: the zenoh session could not be opened (e.g. refused credentials).
    """

    def __init__(
        self,
        channel: object = DEFAULT_CHANNEL,
        *,
        receive_own_messages: object = False,
        connect: object = None,
        listen: object = "auto",
        mode: object = "auto",
        config: object = None,
        allow_remote: object = False,
        open_timeout_s: object = 10.0,
        rx_queue_size: object = 8192,
        node: object = None,
        batch: object = True,
        lowlatency: object = False,
        can_filters: can.typechecking.CanFilters | None = None,
        **kwargs: Any,
    ) -> None:
        unknown = sorted(set(kwargs) - _IGNORED_PYTHON_CAN_KEYS)
        if unknown:
            raise ConfigError(f"zenoh bus: unknown option(s) {unknown}; valid: {list(_OPTIONS)}")
        self._session: zenoh.Session | None = None
        self._held: list[can.Message] | None = None  # frames gathered by hold() until flush()
        self._held_lock = threading.Lock()
        self._in_flight = 0  # sends inside zenoh; shutdown waits for them
        self._send_cv = threading.Condition()
        name = DEFAULT_CHANNEL if channel is None else str(channel)
        if not NAME_RE.match(name):
            raise ConfigError(f"zenoh bus channel {name!r}: use letters, digits, '_', '.', '-'")
        mode_name = str(mode).strip().lower()
        if mode_name not in MODES:
            raise ConfigError(f"zenoh bus option mode={mode!r}: expected one of {list(MODES)}")
        self._receive_own = parse_bool(receive_own_messages, "receive_own_messages")
        self.batching = parse_bool(batch, "batch")
        queue_size = parse_int(rx_queue_size, "rx_queue_size", 1, 10_000_000)
        self.channel_name = name
        self.key = channel_key(name)
        opener = Opener(
            channel=name,
            key=self.key,
            config_path=None if config in (None, "", "none") else str(config),
            allow_remote=parse_bool(allow_remote, "allow_remote"),
            timeout_s=parse_number(open_timeout_s, "open_timeout_s", 0.0, 600.0),
            node=None if node in (None, "") else str(node).lower(),
            lowlatency=parse_bool(lowlatency, "lowlatency"),
        )
        self.lowlatency = opener.lowlatency
        self._opener = opener
        self._session, self.mode = opener.open(connect, listen, mode_name)
        self._rx = Inbox(queue_size, name, None, self.key)
        self._follower: mesh_mod.Follower | None = None
        self._take(opener)
        self._declare()
        self._presence.settle(self._session, MESH_SETTLE_TIMEOUT_S)
        if opener.joined is not None:  # on the descriptor's mesh: follow the channel
            self._follower = mesh_mod.Follower(opener.joined, self._follow)
        _OPEN_BUSES.add(self)
        super().__init__(channel=name, can_filters=can_filters, **kwargs)

    def _take(self, opener: Opener) -> None:
        """Adopt what ``opener`` opened: user, endpoints, sender binding, presence."""
        assert self._session is not None
        self.user = opener.user
        self.listen_endpoints, self.connect_endpoints = opener.listen, opener.connect
        owners = opener.owners
        nodes = None if owners is None else {n for n, _ in owners.values()} | mesh_mod.USERS
        # the receive queue's sender check, and who else is on the channel
        self._rx.rebind(SenderBinding(self.channel_name, owners or {}, nodes))
        self._made_mesh = opener.made_mesh
        self.zid = str(self._session.zid())
        self._presence = Presence(self.channel_name, self.zid, self.key)
        self.channel_info = (
            f"zenoh {self.mode} {self.key} as {self.user} "
            f"listen={','.join(self.listen_endpoints) or '-'} "
            f"connect={','.join(self.connect_endpoints) or '-'}"
        )

    def _follow(self) -> mesh_mod.Mesh | None:
        """The channel's descriptor names another mesh (a run took the channel, or its mesh
        went): open a session on the mesh it names now (an ad-hoc one if none), move every
        entity there and close the old session. The mesh it is on now; None if shut down."""
        old = self._opener
        opener = Opener(
            channel=old.channel,
            key=old.key,
            config_path=old.config_path,
            allow_remote=old.allow_remote,
            timeout_s=old.timeout_s,
            node=old.node,
            lowlatency=old.lowlatency,
        )
        session, mode = opener.open_mesh()
        entities = [getattr(self, e) for e in _ENTITIES]
        with self._send_cv:
            if self._session is None:  # shut down meanwhile
                with contextlib.suppress(zenoh.ZError):
                    session.close()  # type: ignore[no-untyped-call]
                if opener.made_mesh is not None:
                    mesh_mod.withdraw(opener.made_mesh)
                return None
            previous, made = self._session, self._made_mesh
            self._session, self.mode, self._opener = session, mode, opener
            self._take(opener)
            self._declare()
            # a send that took the old publisher finishes before its session closes
            self._send_cv.wait_for(lambda: self._in_flight == 0, SHUTDOWN_SEND_WAIT_S)
        for entity in entities:
            with contextlib.suppress(zenoh.ZError, AttributeError):
                entity.undeclare()
        with contextlib.suppress(zenoh.ZError):
            previous.close()  # type: ignore[no-untyped-call]
        if made is not None:
            mesh_mod.withdraw(made)  # only if the descriptor still names it
        self._presence.settle(session, MESH_SETTLE_TIMEOUT_S)
        LOG.info("%s: moved to the channel's mesh: %s", self.key, self.channel_info)
        return opener.joined

    def _declare(self) -> None:
        session = self._session
        assert session is not None
        presence = f"{PRESENCE_PREFIX}/{self.channel_name}"
        try:
            self._publisher = session.declare_publisher(
                sender_key(self.channel_name, self.user, self.zid),
                express=True,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.REAL_TIME,
                allowed_destination=zenoh.Locality.REMOTE,
            )
            # A client's frame callback runs in zenoh's receiving thread (no hand-over); a hub's
            # receiving thread forwards each frame to the others only after the local callback,
            # so there the callback runs in zenoh's Python thread and never holds it up waiting
            # for the GIL (indirect=True; closed by the threading hook, zenoh-python issue 434).
            self._subscriber = session.declare_subscriber(
                f"{self.key}/**",
                zenoh.handlers.Callback(self._rx.on_sample, indirect=self.mode == "router"),
                allowed_origin=zenoh.Locality.REMOTE,
            )
            self._presence_sub = session.liveliness().declare_subscriber(
                f"{presence}/*",
                zenoh.handlers.Callback(self._presence.on_presence, indirect=False),
                history=True,
            )
            self._roster = session.declare_queryable(
                f"{ROSTER_PREFIX}/{self.channel_name}/{self.zid}",
                zenoh.handlers.Callback(self._presence.on_roster_query, indirect=False),
            )
            # declared after the subscriber: whoever sees the token can already reach it
            self._token = session.liveliness().declare_token(f"{presence}/{self.zid}")
        except zenoh.ZError as exc:
            self._close_session()
            raise BusError(
                f"zenoh bus {self.key}: cannot declare its entities: {zenoh_error_line(exc)}"
            ) from exc

    # -- who else is on this channel, and what the bus refused --------------------------------

    def peers(self) -> set[str]:
        """Zenoh ids of the other buses on this channel that this bus can reach."""
        return self._presence.peers()

    def wait_for_peers(self, count: int, timeout_s: float) -> bool:
        """Block until at least ``count`` other buses are on this channel (or ``timeout_s``)."""
        return self._presence.wait_for_peers(count, timeout_s)

    def foreign_frames(self) -> dict[str, int]:
        """Frames dropped because their key was not their sender's own (a wildcard chunk,
        another role or channel) or another node than the id's owner sent them, per message."""
        return self._rx.foreign_frames()

    def foreign_sources(self) -> dict[str, list[str]]:
        """Per message, the sessions (``node/zid``, or the foreign key) that sent foreign
        frames."""
        return self._rx.foreign_sources()

    def shed_frames(self) -> int:
        """Frames dropped because the receive queue was full (``rx_queue_size``)."""
        return self._rx.shed()

    # -- python-can contract ------------------------------------------------------------------

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._session is None:
            raise can.CanOperationError("zenoh bus is shut down")
        return self._rx.get(timeout), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Publish ``msg`` (gathered instead while :meth:`hold` is on); stamps it with
        ``time.time()``. Blocks while zenoh's queue is full (congestion control BLOCK);
        ``timeout`` is not used."""
        with self._held_lock:
            if self._held is not None:
                self._held.append(msg)
                return
        self._put([msg])

    def send_batch(self, msgs: Iterable[can.Message]) -> None:
        """Publish ``msgs`` in this order as one zenoh sample (up to 255 frames a sample): every
        receiver gets them in this order, as from :meth:`send` one by one, at once."""
        frames = list(msgs)
        with self._held_lock:
            if self._held is not None:
                self._held.extend(frames)
                return
        step = BATCH_MAX if self.batching else 1
        for at in range(0, len(frames), step):
            self._put(frames[at : at + step])

    def hold(self) -> None:
        """From now until :meth:`flush`, frames sent (by any thread) are gathered, not sent
        (with ``batch=False``: nothing changes, each frame goes out as it is sent)."""
        with self._held_lock:
            if self._held is None and self.batching:
                self._held = []

    def flush(self) -> None:
        """Send the frames gathered since :meth:`hold`, in order, as one sample; end the hold."""
        with self._held_lock:
            held, self._held = self._held, None
        if held:
            self.send_batch(held)

    def pending(self) -> bool:
        """A received frame is waiting: ``recv`` returns it without blocking."""
        return self._rx.pending()

    def _put(self, msgs: list[can.Message]) -> None:
        stamp = time.time()
        payload = encode_frame(msgs[0], stamp) if len(msgs) == 1 else encode_frames(msgs, stamp)
        with self._send_cv:
            if self._session is None:
                raise can.CanOperationError("zenoh bus is shut down")
            self._in_flight += 1
        try:
            self._publisher.put(payload)
        except zenoh.ZError as exc:
            raise can.CanOperationError(
                f"zenoh bus {self.key}: send failed: {zenoh_error_line(exc)}"
            ) from exc
        finally:
            with self._send_cv:
                self._in_flight -= 1
                self._send_cv.notify_all()
        if self._receive_own:
            for echo in decode_frames(payload, self.channel_name):
                echo.is_rx = False
                self._rx.put(echo)

    def _close_session(self, session: zenoh.Session | None = None) -> None:
        session, self._session = session or self._session, None
        if session is not None:
            with contextlib.suppress(zenoh.ZError):
                session.close()  # type: ignore[no-untyped-call]
        if self._made_mesh is not None:
            mesh_mod.withdraw(self._made_mesh)
            self._made_mesh = None

    def shutdown(self) -> None:
        """Send what :meth:`hold` gathered, stop periodic tasks, undeclare and close the zenoh
        session. Idempotent."""
        if self._held and self._session is not None:
            with contextlib.suppress(can.CanError):
                self.flush()
        self._held = None
        super().shutdown()
        if self._follower is not None:
            self._follower.stop()
        with self._send_cv:
            session, self._session = self._session, None
            if session is None:
                return
            # A thread still inside publisher.put() when the interpreter finalizes aborts the
            # process ("FATAL: exception not rethrown"); let in-flight sends finish first.
            self._send_cv.wait_for(lambda: self._in_flight == 0, SHUTDOWN_SEND_WAIT_S)
        _OPEN_BUSES.discard(self)
        for entity in _ENTITIES:
            with contextlib.suppress(zenoh.ZError, AttributeError):
                getattr(self, entity).undeclare()
        self._close_session(session)

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        """The channels of this user with a live mesh (the default channel if none)."""
        try:
            channels = mesh_mod.live_channels()
        except (OSError, BusError):
            channels = []
        return [{"interface": "zenoh", "channel": c} for c in channels or [DEFAULT_CHANNEL]]
