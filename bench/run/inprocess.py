"""The synchronous in-process bus: the bench, the rig and the controller in one thread.

On ``--bus virtual`` in lockstep the nodes are no threads: each stands behind its own python-can
bus object (:class:`SwitchboardBus`, wrapped by the bus-fault table of the run when there is one,
exactly as :func:`protocol.bus.open_bus` wraps any bus), and a frame one of them sends is handed to
the :class:`Switchboard`. The switchboard keeps one FIFO of the frames sent and processes it until
it is empty (never by recursion): each frame goes, by function call, to the bench and then to every
node that subscribes to it (``node.receives``), in the order the ports were attached; what a node
answers joins the end of the FIFO. The order is therefore the same in every run, and frames of one
sender keep their order, as on any bus (docs/hil.md "Lockstep").

Time is simulated: the nodes see :attr:`Switchboard.now_s`, which moves only when the bench waits
(an idle round of :class:`bench.run.sync_loop.SyncLoop`: one period passes, every node's ``on_idle``
runs and its status repeats go out as they would on a real bus). A node that raises is dead from
that moment (exit code 1), as a thread that dies.

Every frame also goes out on a python-can ``virtual`` bus of the run's channel (the *tap*), so a
tool of this process (a ``can.Notifier``, a logger) opened on that channel sees the whole bus, and a
frame another bus sends on it (another bench) reaches this one.
"""

from __future__ import annotations

import logging
import sys
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import can.interfaces.virtual

from bench.run import nodes as nodes_mod
from bench.run.nodes import EXIT_USAGE
from protocol import bus as bus_mod
from protocol import codec
from protocol.bus_faults import BusFaults
from protocol.errors import ConfigError

LOG = logging.getLogger(__name__)


class SyncNodeLogic(Protocol):
    """What the switchboard needs of a node (the sans-IO rig or controller)."""

    name: str
    receives: frozenset[int]

    @property
    def stopped(self) -> bool: ...

    def on_frame(self, msg: can.Message, now_s: float) -> list[can.Message]: ...

    def on_idle(self, now_s: float) -> list[can.Message]: ...


class Routes(dict[int, tuple[Callable[[can.Message], None], ...]]):
    """Per frame id, the calls that hand a frame of one sender to its receivers (a cache)."""

    def __init__(self, sender: Port | None) -> None:
        super().__init__()
        self.sender = sender


@dataclass(eq=False)
class Port:
    """One attachment to the switchboard: the bench (every frame) or a node (what it receives)."""

    name: str
    receives: frozenset[int] | None  # None: every frame
    handler: Callable[[can.Message], None] | None = None  # the bench's frame handler
    node: SyncNode | None = None
    own: bool = False  # the bench's own frames come back to it (is_rx False)
    inbox: deque[can.Message] = field(default_factory=deque)
    routes: Routes = field(init=False)

    def __post_init__(self) -> None:
        self.routes = Routes(self)


class Switchboard:
    """Delivers every frame sent by function call, in a deterministic order (see the module)."""

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.now_s = 0.0
        self.ports: list[Port] = []
        self.delivered = 0
        self._fifo: deque[tuple[Routes, can.Message]] = deque()
        self._foreign = Routes(None)  # the routes of frames from the tap
        self.tap: can.interfaces.virtual.VirtualBus | None = None  # opened by open()

    def open(self) -> None:
        """Open the tap: a python-can ``virtual`` bus on the run's channel."""
        if self.tap is None:
            self.tap = can.interfaces.virtual.VirtualBus(channel=self.channel)

    def attach(self, port: Port) -> Port:
        self.ports.append(port)
        self._forget_routes()
        return port

    def _forget_routes(self) -> None:
        self._foreign.clear()
        for port in self.ports:
            port.routes.clear()

    def set_handler(self, name: str, handler: Callable[[can.Message], None]) -> None:
        """Frames for port ``name`` go to ``handler`` (the bench's frame handler)."""
        for port in self.ports:
            if port.name == name:
                port.handler = handler
        self._forget_routes()

    def post(self, sender: Port | None, msg: can.Message) -> None:
        """A frame sent by ``sender`` (None: from the tap); delivered by :meth:`run`."""
        if sender is not None and sender.own:
            msg.is_rx = False
        self._fifo.append((self._foreign if sender is None else sender.routes, msg))

    def _route(self, routes: Routes, frame_id: int) -> tuple[Callable[[can.Message], None], ...]:
        """Who gets a frame of ``frame_id`` from ``routes.sender``, in attach order (never the
        sender itself, but the bench its own frames), as the calls that hand it over."""
        route = tuple(
            self._receiver(p)
            for p in self.ports
            if (p.receives is None or frame_id in p.receives) and (p.own or p is not routes.sender)
        )
        routes[frame_id] = route
        return route

    def _receiver(self, port: Port) -> Callable[[can.Message], None]:
        if port.handler is not None:
            return port.handler
        if port.node is not None:
            return port.node.deliver
        return port.inbox.append

    def run(self) -> int:
        """Deliver until nothing is left to deliver (quiescent); returns the frames delivered."""
        fifo = self._fifo
        if not fifo:
            return 0
        popleft = fifo.popleft
        foreign = self._foreign
        tap = self.tap
        tapped = tap is not None and len(tap.channel) > 1  # another bus on the run's channel
        n = 0
        while fifo:
            routes, msg = popleft()
            n += 1
            if tapped and routes is not foreign:
                tap.send(msg)  # type: ignore[union-attr]
            route = routes.get(msg.arbitration_id)
            if route is None:
                route = self._route(routes, msg.arbitration_id)
            for receive in route:
                receive(msg)
        self.delivered += n
        return n

    def drain_tap(self) -> None:
        """Frames other buses of this process sent on the run's channel join the FIFO."""
        inbox = getattr(self.tap, "queue", None)  # the virtual bus's receive queue
        if inbox is not None and inbox.empty():
            return  # nothing came (a recv would raise and catch queue.Empty inside)
        while self.tap is not None:
            msg = self.tap.recv(0)
            if msg is None:
                return
            self.post(None, msg)

    def shutdown(self) -> None:
        if self.tap is not None:
            self.tap.shutdown()


class SwitchboardBus(can.BusABC):
    """A node's (or the bench's) python-can bus on the switchboard.

    ``send`` hands the frame to the switchboard; ``recv`` returns what was delivered to this port
    (running the switchboard while nothing is there). Filters work as on any python-can bus.
    """

    def __init__(self, board: Switchboard, port: Port, **kwargs: Any) -> None:
        self.board = board
        self.port = port
        self.channel_info = f"in-process switchboard {board.channel!r} ({port.name})"
        self._channel = board.channel
        self._own = port.own
        self._append = board._fifo.append
        self._routes = port.routes
        super().__init__(channel=board.channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        msg.channel = self._channel
        if self._own:
            msg.is_rx = False
        self._append((self._routes, msg))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        inbox = self.port.inbox
        if not inbox:
            self.board.run()
        return (inbox.popleft() if inbox else None), False


@dataclass
class Built:
    """A node built from its command line: its logic, bus spec, whether it exits on a BenchSync
    Stop, and what to close at the end (a user law's host process)."""

    logic: SyncNodeLogic
    bus_spec: str
    exit_on_stop: bool
    close: Callable[[], None] | None = None


class SyncNode(nodes_mod.Node):
    """A rig or controller driven by the switchboard (``poll()`` is None while it runs).

    :meth:`start` builds it (``build()``, as its package's ``main`` would) and attaches it to the
    switchboard behind its own bus; :meth:`stop` closes both.
    """

    def __init__(
        self, board: Switchboard, name: str, argv: list[str], build: Callable[[], Built]
    ) -> None:
        self.name = name
        self.argv = argv
        self.returncode: int | None = None
        self.error: BaseException | None = None
        self.logic: SyncNodeLogic | None = None
        self.bus: can.BusABC | None = None
        self.exit_on_stop = False
        self._build = build
        self._board = board
        self._close: Callable[[], None] | None = None
        self._sync_id = codec.load().frame_id("BenchSync")

    def start(self) -> None:
        try:
            built = self._build()
        except Exception as err:  # as its main() would: one line, exit 2 (bad input) or 1
            print(f"{self.name}: error: {err}", file=sys.stderr)
            self.returncode = EXIT_USAGE if isinstance(err, ConfigError) else 1
            return
        self.logic, self.exit_on_stop, self._close = built.logic, built.exit_on_stop, built.close
        board = self._board
        port = board.attach(Port(self.name, frozenset(built.logic.receives), node=self))
        # the run's fault table at the node's edge, as protocol.bus.open_bus wraps any bus
        self.bus = bus_mod.with_faults(SwitchboardBus(board, port), built.bus_spec, role=self.name)
        self._send = self.bus.send
        self._on_frame = built.logic.on_frame
        self.idle(board.now_s)

    def deliver(self, msg: can.Message) -> None:
        """``msg`` to the node, at the switchboard's simulated time; what it answers is sent."""
        if self.returncode is not None:
            return
        try:
            out = self._on_frame(msg, self._board.now_s)
        except Exception as err:  # the node's death, as a thread's that raises
            self._die(err)
            return
        send = self._send
        for m in out:
            send(m)
        if msg.arbitration_id == self._sync_id and self.exit_on_stop and self.logic is not None:
            if self.logic.stopped:  # only a BenchSync stops a node
                self.returncode = 0

    def idle(self, now_s: float) -> None:
        if self.returncode is not None or self.logic is None:
            return
        try:
            out = self.logic.on_idle(now_s)
        except Exception as err:
            self._die(err)
            return
        for m in out:
            self._send(m)

    def _die(self, err: Exception) -> None:
        LOG.error("the %s raised %s: %s", self.name, type(err).__name__, err, exc_info=err)
        self.error = err
        self.returncode = 1

    def poll(self) -> int | None:
        return self.returncode

    def stop(self, timeout_s: float) -> int | None:
        """Close the node's bus and what the node owns (a user law's host process)."""
        if self.returncode is None and self.logic is not None:
            self.returncode = 0
        try:
            if self.bus is not None:
                self.bus.shutdown()
        finally:
            if self._close is not None:
                close, self._close = self._close, None
                close()
        return self.returncode


def wall_clock_faults(faults: BusFaults) -> list[str]:
    """The parts of a bus-fault table defined on the wall clock (they need the threaded path)."""
    why = [
        f"{r.message}: delay_s/jitter_s" for r in faults.rules if r.delay_s > 0 or r.jitter_s > 0
    ]
    why += [f"{n.node}: babble_message" for n in faults.nodes if n.babble_message]
    return why


def bench_bus(
    board: Switchboard, spec: str, handler: Callable[[can.Message], None] | None = None
) -> can.BusABC:
    """The bench's bus: every frame, its own ones included (``receive_own_messages``)."""
    port = board.attach(Port("bench", None, handler=handler, own=True))
    return bus_mod.with_faults(SwitchboardBus(board, port), spec, role="bench")
