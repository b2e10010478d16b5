"""The bus factory: the one place a CAN bus is opened from a configuration string.

Spec grammar (``BusSpec``)::

    <interface>[:<channel>][?key=value&key2=value2]

    virtual                      python-can virtual bus, channel "shield_hil" (one process)
    virtual:rig1
    zenoh                        the project's zenoh interface, channel "shield_hil"
    zenoh:rig1?connect=tcp/127.0.0.1:7470&listen=auto
    socketcan:can0?bitrate=500000
    pcan:PCAN_USBBUS1?bitrate=500000

Three options belong to the factory and are not passed on: ``faults=<path>`` wraps the bus in
:class:`protocol.bus_faults.FaultInjectingBus` with the ``[faults.bus]`` table of that TOML file,
``fault_role=<bench|rig|controller>`` says whose frames these are (default: ``role``), and
``fault_seed=<n>`` seeds it unless the table has its own seed.

Option values are cast like python-can's ``--bus-kwargs`` (ints, floats, true/false) and passed
to ``can.Bus``. ``virtual`` and ``zenoh`` are emulated buses; every other interface reaches real
hardware and, unless opened with ``arm=True``, is wrapped so that it can receive but never send.
"""

from __future__ import annotations

import logging
import urllib.parse
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Final

import can
import can.broadcastmanager
import can.interfaces
import can.util

from protocol.errors import ConfigError, NotArmedError

if TYPE_CHECKING:
    from protocol.interfaces.zenoh.mesh import RunMesh

LOG = logging.getLogger(__name__)

DEFAULT_CHANNEL: Final = "shield_hil"
#: Interfaces that never reach hardware. Everything else is "real" and needs arming to send.
EMULATED_INTERFACES: Final = frozenset({"virtual", "zenoh"})
#: Interfaces the project's network policy forbids (multicast leaves loopback).
FORBIDDEN_INTERFACES: Final = {"udp_multicast": "it uses IP multicast; use zenoh instead"}
_SAFE_CHARS: Final = "/:,[]@"
#: longest channel name of a spec (a zenoh channel names a file of the runtime directory)
CHANNEL_MAX: Final = 200
#: options of the factory itself (see the module docstring), on every interface
FACTORY_OPTIONS: Final = ("faults", "fault_role", "fault_seed")
#: what python-can's ``virtual`` interface takes besides the channel
VIRTUAL_OPTIONS: Final = ("rx_queue_size", "preserve_timestamps", "protocol")


@dataclass(frozen=True)
class BusSpec:
    """A parsed bus spec. ``str(spec)`` gives a spec string that parses back to an equal spec."""

    interface: str
    channel: str | None
    options: tuple[tuple[str, str], ...] = field(default=())

    def __post_init__(self) -> None:
        if not self.interface or any(c in self.interface for c in ":?&="):
            raise ConfigError(f"bus spec interface {self.interface!r}: expected a name")
        if self.channel is not None and ("?" in self.channel or not self.channel):
            raise ConfigError(f"bus spec channel {self.channel!r}: non-empty, without '?'")
        if self.channel is not None and len(self.channel) > CHANNEL_MAX:
            raise ConfigError(
                f"bus spec channel {self.channel[:40]!r}...: {len(self.channel)} characters; "
                f"valid: 1 to {CHANNEL_MAX}"
            )
        keys = [key for key, _ in self.options]
        if len(set(keys)) != len(keys):
            raise ConfigError(f"bus spec options {keys}: each key at most once")

    @property
    def kwargs(self) -> dict[str, Any]:
        """Options cast like python-can's CLI does (``500000`` -> int, ``true`` -> bool)."""
        return {key: can.util.cast_from_string(value) for key, value in self.options}

    def __str__(self) -> str:
        text = self.interface if self.channel is None else f"{self.interface}:{self.channel}"
        if self.options:
            text += "?" + urllib.parse.urlencode(self.options, safe=_SAFE_CHARS)
        return text


def parse_bus_spec(spec: str) -> BusSpec:
    """Parse ``<interface>[:<channel>][?k=v&...]``; virtual and zenoh default to "shield_hil".

    :raises ConfigError: for an empty spec, an empty option key, or a repeated option.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"bus spec {spec!r}: expected '<interface>[:<channel>][?k=v&...]'")
    head, _, query = spec.strip().partition("?")
    interface, sep, channel = head.partition(":")
    interface = interface.strip().lower()
    channel_or_none: str | None = channel.strip() if sep else None
    if channel_or_none == "":
        raise ConfigError(f"bus spec {spec!r}: empty channel after ':'")
    if channel_or_none is None and interface in EMULATED_INTERFACES:
        channel_or_none = DEFAULT_CHANNEL
    try:
        pairs = urllib.parse.parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError as exc:
        raise ConfigError(f"bus spec {spec!r}: options must be 'k=v&k2=v2' ({exc})") from exc
    for key, _ in pairs:
        if not key.isidentifier():
            raise ConfigError(f"bus spec {spec!r}: option name {key!r} is not an identifier")
    return BusSpec(interface=interface, channel=channel_or_none, options=tuple(pairs))


def check_bus_spec(spec: str | BusSpec) -> BusSpec:
    """What can be known of a spec without opening it: ``virtual`` takes only its own options,
    a ``zenoh`` channel is a name (letters, digits, ``_ . -``) and its endpoints are well formed,
    with a port in range (:func:`protocol.interfaces.zenoh.config.parse_endpoints`).

    :raises ConfigError: one line naming the bad part and what is valid.
    """
    parsed = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    keys = [key for key, _ in parsed.options]
    if parsed.interface == "virtual":
        valid = (*VIRTUAL_OPTIONS, *FACTORY_OPTIONS)
        unknown = [key for key in keys if key not in valid]
        if unknown:
            raise ConfigError(
                f"bus spec {parsed}: unknown option {unknown[0]!r} of the virtual bus; "
                f"valid: {', '.join(valid)}"
            )
    elif parsed.interface == "zenoh":
        from protocol.interfaces.zenoh.config import parse_endpoints
        from protocol.interfaces.zenoh.wire import NAME_RE

        channel = parsed.channel or DEFAULT_CHANNEL
        if not NAME_RE.match(channel):
            raise ConfigError(
                f"bus spec {parsed}: zenoh channel {channel!r} is not a name; use letters, "
                "digits, '_', '.', '-'"
            )
        options = dict(parsed.options)
        connect = parse_endpoints(options.get("connect"), "connect")
        listen = options.get("listen")
        explicit = listen is not None and listen.strip().lower() != "auto"
        if explicit:
            parse_endpoints(listen, "listen")
        if explicit and not connect and "config" not in options:
            raise ConfigError(
                f"bus spec {parsed}: listen={listen} without connect= reaches nobody; drop "
                "listen= (the channel's own mesh) or give connect=tcp/127.0.0.1:PORT"
            )
    return parsed


def is_real_interface(spec: str | BusSpec) -> bool:
    """True when the spec reaches hardware (anything but ``virtual`` and ``zenoh``)."""
    parsed = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    return parsed.interface not in EMULATED_INTERFACES


class ReceiveOnlyBus(can.BusABC):
    """Wraps a real bus that was opened unarmed: receiving works, sending raises NotArmedError.

    Filters are applied by the wrapped bus (possibly in hardware).
    """

    def __init__(self, inner: can.BusABC, spec: BusSpec, role: str | None = None) -> None:
        self.inner = inner
        self.spec = spec
        self.role = role
        self.channel_info = f"receive-only (not armed): {inner.channel_info}"
        self._wrapped = False
        super().__init__(channel=spec.channel or "")
        self._wrapped = True  # from now on set_filters goes to the wrapped bus

    def _refusal(self) -> NotArmedError:
        who = f"{self.role} " if self.role else ""
        return NotArmedError(
            f"{who}bus {self.spec} is a real CAN interface opened without arming; nothing is "
            "sent. Pass --arm (bench CLI) or --hil-arm (pytest) to allow sending to hardware"
        )

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise self._refusal()

    def _send_periodic_internal(
        self, *args: Any, **kwargs: Any
    ) -> can.broadcastmanager.CyclicSendTaskABC:
        raise self._refusal()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), True

    def set_filters(self, filters: can.typechecking.CanFilters | None = None) -> None:
        if getattr(self, "_wrapped", False):
            self.inner.set_filters(filters)

    @property
    def state(self) -> can.BusState:
        return self.inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.inner.state = new_state

    @property
    def protocol(self) -> can.CanProtocol:
        return self.inner.protocol

    def fileno(self) -> int:
        return self.inner.fileno()

    def flush_tx_buffer(self) -> None:
        """Nothing was ever queued for sending."""

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


def open_bus(
    spec: str | BusSpec,
    *,
    arm: bool = False,
    receive_own_messages: bool = False,
    role: str | None = None,
) -> can.BusABC:
    """Open the bus described by ``spec`` (see the module docstring).

    :param arm: allow sending on a real interface. Without it a real bus is receive-only.
    :param receive_own_messages: also receive the frames this bus sends.
    :param role: who opens the bus ("rig", "controller", "bench", ...), for logs and errors.
    :raises ConfigError: unknown or forbidden interface, bad options.
    :raises NotArmedError: later, from ``send()``, on an unarmed real interface.
    """
    parsed = check_bus_spec(spec)
    valid = can.interfaces.VALID_INTERFACES
    if parsed.interface in FORBIDDEN_INTERFACES:
        raise ConfigError(
            f"bus spec {parsed}: interface {parsed.interface!r} is not allowed: "
            f"{FORBIDDEN_INTERFACES[parsed.interface]}"
        )
    if parsed.interface not in valid:
        raise ConfigError(
            f"bus spec {parsed}: unknown interface {parsed.interface!r}; valid: "
            f"{sorted(set(valid) - set(FORBIDDEN_INTERFACES))}"
        )
    kwargs = parsed.kwargs
    faults_path = kwargs.pop("faults", None)
    fault_role = str(kwargs.pop("fault_role", role or "bench"))
    fault_seed = int(kwargs.pop("fault_seed", 0))
    if "receive_own_messages" in kwargs:
        raise ConfigError(f"bus spec {parsed}: pass receive_own_messages to open_bus, not the spec")
    if receive_own_messages:
        kwargs["receive_own_messages"] = True
    if parsed.channel is not None:
        kwargs["channel"] = parsed.channel
    if parsed.interface == "zenoh" and role is not None:
        kwargs.setdefault("node", role)
    try:
        bus = can.Bus(interface=parsed.interface, ignore_config=True, **kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bus spec {parsed}: {exc}") from exc
    except (OSError, can.CanError, ImportError) as exc:  # no such device, no driver, no support
        raise ConfigError(
            f"bus spec {parsed}: cannot open the {parsed.interface} interface: "
            f"{exc} (is the device present and its driver installed?)"
        ) from exc
    real = is_real_interface(parsed)
    LOG.info(
        "%s opened %s (%s)",
        role or "process",
        parsed,
        "armed" if arm and real else "receive-only" if real else "emulated",
    )
    if real and not arm:
        bus = ReceiveOnlyBus(bus, parsed, role)
    return _wrap_faults(bus, faults_path, fault_role, fault_seed)


def with_faults(bus: can.BusABC, spec: str | BusSpec, *, role: str | None = None) -> can.BusABC:
    """``bus`` behind the fault table of ``spec`` (its ``faults=`` options), as :func:`open_bus`
    wraps the bus it opens; ``bus`` itself when the spec names no fault table."""
    parsed = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    kwargs = parsed.kwargs
    return _wrap_faults(
        bus,
        kwargs.get("faults"),
        str(kwargs.get("fault_role", role or "bench")),
        int(kwargs.get("fault_seed", 0)),
    )


def _wrap_faults(bus: can.BusABC, path: Any, role: str, seed: int) -> can.BusABC:
    if path is None:
        return bus
    from protocol.bus_faults import FaultInjectingBus, load_bus_faults

    return FaultInjectingBus(bus, load_bus_faults(str(path), default_seed=seed), role)


def make_run_mesh(
    spec: str | BusSpec, *, roster: Sequence[str], started: Sequence[str], db: Any = None
) -> RunMesh | None:
    """The private mesh of one run, for a ``zenoh`` spec that names no endpoint (else None).

    Call it before starting the nodes; the bus this process then opens on the channel is the
    mesh's hub, and each node started gets its credential from :meth:`RunMesh.child_secret`.
    Close it at the end of the run (it removes the channel's descriptor).

    :param roster: every node of the run, e.g. ``("bench", "rig", "controller")``.
    :param started: the nodes this process starts (the others are external).
    :param db: a cantools database (default: the project's DBC); a message id is owned by its
        DBC sender.
    """
    parsed = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    if parsed.interface != "zenoh" or any(
        k in ("connect", "listen", "config", "mode") for k, _ in parsed.options
    ):
        return None
    from protocol.interfaces.zenoh.binding import owners_from_dbc
    from protocol.interfaces.zenoh.mesh import RunMesh

    if db is None:
        from protocol.dbc import load

        db = load().db  # the one protocol database, loaded once

    return RunMesh(parsed.channel or DEFAULT_CHANNEL, roster, started, owners_from_dbc(db, roster))


def bus_report(bus: can.BusABC) -> dict[str, Any]:
    """What the bus (or the bus inside a wrapper) refused: ``foreign_frames`` (per message),
    ``foreign_sources`` (sessions per message) and ``shed_frames`` (receive queue full)."""
    inner: Any = bus
    while not hasattr(inner, "foreign_frames") and hasattr(inner, "inner"):
        inner = inner.inner
    if not hasattr(inner, "foreign_frames"):
        return {"foreign_frames": {}, "foreign_sources": {}, "shed_frames": 0}
    return {
        "foreign_frames": inner.foreign_frames(),
        "foreign_sources": inner.foreign_sources(),
        "shed_frames": inner.shed_frames(),
    }
