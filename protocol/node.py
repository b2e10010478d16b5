"""The shell every CAN node shares: the :class:`Node` protocol, the one :func:`serve` loop, the
heartbeat builder and the clip to a signal's DBC range.

A node holds its logic without a bus (sans-IO): ``on_frame(msg, now_s)`` returns the frames to send
in answer, ``on_idle(now_s)`` the frames due because time passed. :func:`serve` moves frames
between a ``can.BusABC`` and a node; an in-process caller may instead hand frames to the node by
function call. Frame rates (docs/hil.md "Frame rates"): a node's heartbeat goes out every
:func:`heartbeat_interval_steps` steps, and at once when its state or reason changes.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Callable
from typing import Protocol

import can

from protocol import codec
from protocol.realtime import GcPacer

#: The reason :func:`serve` returns when a BenchSync Stop ended it (``exit_on_stop``).
STOPPED_BY_BENCH = "BenchSync Stop received (--exit-on-stop)"
#: The reason :func:`serve` returns when ``stop_event`` ended it.
STOP_REQUESTED = "stop requested"
#: Largest ``--diag-every`` (steps between two diagnostics frames, and lockstep heartbeats).
DIAG_EVERY_MAX = 1000
#: Frames :func:`serve` handles at most before it sends the answers gathered (one batch).
DRAIN_FRAMES = 64
#: The heartbeat's counters of dropped frames, each saturating at its DBC maximum.
COUNTER_SIGNALS = ("CrcErrors", "CounterErrors", "RejectedFrames")


class Node(Protocol):
    """A CAN node without a bus inside (the rig emulator, the controller)."""

    name: str  # "rig" | "controller"
    receives: frozenset[int]  # arbitration ids it subscribes to (decodes)

    @property
    def stopped(self) -> bool:
        """A BenchSync Stop arrived."""
        ...

    def on_frame(self, msg: can.Message, now_s: float) -> list[can.Message]:
        """Handle one received frame at wall time ``now_s`` (monotonic s); frames to send."""
        ...

    def on_idle(self, now_s: float) -> list[can.Message]:
        """Time passed (with or without a frame): the frames due on the wall clock."""
        ...


def serve(
    bus: can.BusABC,
    node: Node,
    stop_event: threading.Event,
    *,
    exit_on_stop: bool = False,
    poll_s: float = 0.02,
    gc_pacer: GcPacer | None = None,
) -> str:
    """Move frames between ``bus`` and ``node`` until ``stop_event`` is set, or a BenchSync Stop
    arrives with ``exit_on_stop``. Returns why it ended. It never sleeps on the wall clock: it
    blocks in ``bus.recv`` for at most ``poll_s``. After each frame (or each empty wait) the node's
    ``on_idle`` runs, so wall-clock duties keep their pace while frames flow.

    On a bus with ``pending()`` and ``send_batch()`` (the ``zenoh`` interface) the frames already
    received are handled together (at most :data:`DRAIN_FRAMES`) and the answers go out in their
    order as one batch; on any other bus each answer is sent as it comes.

    With ``gc_pacer`` (a node under ``--rt``) the garbage collector runs only when a wait for a
    frame timed out (the slack between steps; :class:`protocol.realtime.GcPacer`).
    """
    pending = getattr(bus, "pending", None)
    send_batch = getattr(bus, "send_batch", None)

    def emit(out: list[can.Message]) -> None:
        if send_batch is not None and len(out) > 1:
            send_batch(out)
        else:
            for m in out:
                bus.send(m)

    emit(node.on_idle(time.monotonic()))
    if gc_pacer is not None:
        gc_pacer.start()
    try:
        return _serve_loop(bus, node, stop_event, emit, pending, exit_on_stop, poll_s, gc_pacer)
    finally:
        if gc_pacer is not None:
            gc_pacer.stop()


def _serve_loop(
    bus: can.BusABC,
    node: Node,
    stop_event: threading.Event,
    emit: Callable[[list[can.Message]], None],
    pending: Callable[[], int] | None,
    exit_on_stop: bool,
    poll_s: float,
    gc_pacer: GcPacer | None,
) -> str:
    while not stop_event.is_set():
        msg = bus.recv(timeout=poll_s)
        if gc_pacer is not None:
            if msg is None:
                gc_pacer.slack(poll_s)
            else:
                gc_pacer.frame()
        out: list[can.Message] = []
        for _ in range(DRAIN_FRAMES):
            now = time.monotonic()
            if msg is not None:
                out += node.on_frame(msg, now)
            out += node.on_idle(now)
            if msg is None or pending is None or not pending() or (exit_on_stop and node.stopped):
                break
            msg = bus.recv(timeout=0)
        emit(out)
        if exit_on_stop and node.stopped:
            return STOPPED_BY_BENCH
    return STOP_REQUESTED


def frame_ids(db: codec.ProtocolDatabase, names: tuple[str, ...] | list[str]) -> frozenset[int]:
    """The arbitration ids of the messages ``names`` (a node's ``receives``)."""
    return frozenset(db.frame_id(n) for n in names)


def check_every(name: str, value: object, hi: int = DIAG_EVERY_MAX) -> int:
    """``value`` as a step interval (an int in [1, hi]); else a one-line ``ConfigError``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= hi:
        from protocol.errors import ConfigError

        raise ConfigError(f"{name} {value!r}: expected an integer in [1, {hi}]")
    return value


# ---- ranges -------------------------------------------------------------------------------------


def signal_range(db: codec.ProtocolDatabase, message: str, signal: str) -> tuple[float, float]:
    """``(minimum, maximum)`` of ``message.signal`` in the DBC (infinite where it sets none)."""
    sig = db.message(message).get_signal_by_name(signal)
    lo = float(sig.minimum) if sig.minimum is not None else -math.inf
    hi = float(sig.maximum) if sig.maximum is not None else math.inf
    return lo, hi


def clip(value: float, bounds: tuple[float, float]) -> float:
    """``value`` clipped into ``bounds`` (NaN stays NaN: the codec refuses it)."""
    lo, hi = bounds
    return min(max(value, lo), hi)


class SignalRanges:
    """The DBC ranges of one message's signals, read once."""

    def __init__(self, db: codec.ProtocolDatabase, message: str) -> None:
        self.message = message
        self.bounds = {
            s.name: signal_range(db, message, s.name) for s in db.message(message).signals
        }

    def clip(self, signal: str, value: float) -> float:
        """``value`` clipped into the range of ``signal``."""
        return clip(value, self.bounds[signal])

    def inside(self, signal: str, value: float) -> bool:
        """``value`` is finite and inside the range of ``signal``."""
        lo, hi = self.bounds[signal]
        return math.isfinite(value) and lo <= value <= hi


# ---- heartbeat ----------------------------------------------------------------------------------


@functools.lru_cache(maxsize=256)
def heartbeat_interval_steps(
    db: codec.ProtocolDatabase, message: str, *, mode: str, period_s: float, every: int
) -> int:
    """Steps between two heartbeats of ``message``: ``every`` in lockstep; in realtime the DBC
    cycle time (``GenMsgCycleTime``) in periods, rounded, at least 1 (1 when the DBC sets none).
    A pure function of its inputs, kept per input (every node asks at every step)."""
    if mode != "Realtime":
        return max(1, int(every))
    cycle_ms = db.info[message].cycle_time_ms
    if not cycle_ms or not (period_s > 0 and math.isfinite(period_s)):
        return 1
    return max(1, round(cycle_ms * 1e-3 / period_s))


class HeartbeatCounter:
    """One node's ``Heartbeat_*`` frames: the alive counter (mod 16) and the dropped-frame counts,
    each saturated at its signal's maximum in the DBC.

    :param db: the protocol database.
    :param message: ``Heartbeat_Bench``, ``Heartbeat_Rig`` or ``Heartbeat_Controller``.
    """

    def __init__(self, db: codec.ProtocolDatabase, message: str) -> None:
        self.message = message
        self.db = db
        self.ranges = SignalRanges(db, message)
        self.saturation = {name: int(self.ranges.bounds[name][1]) for name in COUNTER_SIGNALS}
        self.alive = 0  # the AliveCounter of the next heartbeat
        self.sent_wall_s = -math.inf  # wall time of the last heartbeat built
        self.sent_state: tuple[str, str] | None = None  # (NodeState, Reason) of the last one

    def signals(
        self, state: str, reason: str, *, crc_errors: int, counter_errors: int, rejected: int
    ) -> dict[str, codec.SignalValue]:
        """The next heartbeat's signals; advances the alive counter."""
        sat = self.saturation
        out: dict[str, codec.SignalValue] = {
            "NodeState": state,
            "AliveCounter": self.alive,
            "Reason": reason,
            "CrcErrors": min(int(crc_errors), sat["CrcErrors"]),
            "CounterErrors": min(int(counter_errors), sat["CounterErrors"]),
            "RejectedFrames": min(int(rejected), sat["RejectedFrames"]),
        }
        self.alive = (self.alive + 1) % codec.COUNTER_MODULO
        self.sent_state = (state, reason)
        return out

    def message_for(
        self,
        tx: codec.Transmitter,
        state: str,
        reason: str,
        stats: codec.ReceiveStats,
        now_s: float,
        *,
        rejected_extra: int = 0,
    ) -> can.Message:
        """The next heartbeat frame, counting the drops of ``stats`` (plus ``rejected_extra``)."""
        signals = self.signals(
            state,
            reason,
            crc_errors=stats.crc_errors,
            counter_errors=stats.counter_errors,
            rejected=stats.rejected + rejected_extra,
        )
        self.sent_wall_s = now_s
        return tx.message(self.message, signals)

    def due(self, step: int, interval_steps: int, state: str, reason: str) -> bool:
        """A heartbeat is due at ``step``: a multiple of the interval, or a new state or reason."""
        return step % max(1, interval_steps) == 0 or self.sent_state != (state, reason)

    def due_at(
        self, step: int, *, mode: str, period_s: float, every: int, state: str, reason: str
    ) -> bool:
        """:meth:`due` with the interval of :func:`heartbeat_interval_steps` for ``mode``."""
        interval = heartbeat_interval_steps(
            self.db, self.message, mode=mode, period_s=period_s, every=every
        )
        return self.due(step, interval, state, reason)
