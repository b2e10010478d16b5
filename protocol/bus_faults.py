"""Seeded fault injection on the bus: a python-can bus that wraps another and misbehaves on purpose.

Faults apply to the frames a node *sends* (every message has one sender, so this covers the whole
bus). The table is the ``[faults.bus]`` of a scenario::

    [faults.bus]
    seed = 7                      # optional; default: the run's seed
    [[faults.bus.rule]]
    message = "ThrustCmd"         # a DBC message name, or "*" for every message this node sends
    drop_rate = 0.05              # probability a frame is lost
    duplicate_rate = 0.0          # probability a frame is sent twice (a replay: counter repeats)
    corrupt_rate = 0.0            # probability one random bit of the data flips (E2E must catch it)
    reorder_rate = 0.0            # probability a frame is held back and sent after the next one
    delay_s = 0.0                 # every frame delayed by this much wall clock ...
    jitter_s = 0.0                # ... plus uniform [0, jitter_s)
    after_frames = 0              # the rule acts from this frame of the message on
    until_frames = -1             # ... up to this one (-1: to the end)
    [[faults.bus.node]]
    node = "controller"           # bench | rig | controller
    silent_after_frames = 200     # the node falls silent: sends nothing after this many frames
    babble_message = "ThrustCmd"  # a babbling node: floods the bus with garbage under this id
    babble_rate_hz = 2000.0
    babble_after_frames = 100
    crash_after_frames = 300      # the node's process dies (SIGKILL) when it sends this frame

A babbling node floods from its own bus: on a zenoh mesh its garbage goes out from its own
session on its own key, so garbage under an id the node owns (a babbling controller's ThrustCmd)
reaches every receiver's E2E check and is counted there (CrcErrors), while garbage under another
node's id is dropped before that by every receiver's sender binding and counted as foreign.

Every decision comes from a ``numpy`` generator per message seeded by ``(seed, node, id)``, so a
lockstep run with the same seed injects the same faults into the same frames. What was injected
is counted in :attr:`counts`.
"""

from __future__ import annotations

import heapq
import os
import signal
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from protocol import codec
from protocol.errors import ConfigError, UnknownFrameError
from protocol.files import read_toml
from protocol.tables import array_of_tables, build, check_value, short

NODES = ("bench", "rig", "controller")


@dataclass(frozen=True)
class MessageRule:
    message: str = "*"
    drop_rate: float = 0.0
    duplicate_rate: float = 0.0
    corrupt_rate: float = 0.0
    reorder_rate: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    after_frames: int = 0
    until_frames: int = -1

    def __post_init__(self) -> None:
        for name in ("drop_rate", "duplicate_rate", "corrupt_rate", "reorder_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"faults.bus.rule.{name} = {value!r} is outside [0, 1]")
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            if not 0.0 <= value <= 10.0:
                raise ConfigError(f"faults.bus.rule.{name} = {value!r} is outside [0, 10] s")
        if self.message != "*":
            _message(self.message, "faults.bus.rule.message")

    def active(self, n: int) -> bool:
        return n >= self.after_frames and (self.until_frames < 0 or n <= self.until_frames)


@dataclass(frozen=True)
class NodeRule:
    node: str
    silent_after_frames: int = -1
    babble_message: str | None = None
    babble_rate_hz: float = 1000.0
    babble_after_frames: int = 0
    crash_after_frames: int = -1

    def __post_init__(self) -> None:
        if self.node not in NODES:
            raise ConfigError(f"faults.bus.node.node = {self.node!r} is not one of {list(NODES)}")
        if self.babble_message is not None:
            _message(self.babble_message, "faults.bus.node.babble_message")
        if not 0.0 < self.babble_rate_hz <= 20000.0:
            raise ConfigError(
                f"faults.bus.node.babble_rate_hz = {self.babble_rate_hz!r} is outside (0, 20000]"
            )


@dataclass(frozen=True)
class BusFaults:
    rules: tuple[MessageRule, ...] = ()
    nodes: tuple[NodeRule, ...] = ()
    seed: int = 0

    @property
    def empty(self) -> bool:
        return not self.rules and not self.nodes


def _message(name: str, key: str) -> None:
    try:
        codec.load().message(name)
    except UnknownFrameError as err:
        raise ConfigError(f"{key}: {err}") from None


def parse_bus_faults(table: dict[str, Any], *, default_seed: int = 0) -> BusFaults:
    """Validate a ``[faults.bus]`` table.

    :raises ConfigError: an unknown key, a value of the wrong type, a rate outside [0, 1], an
        unknown message or node; one line naming the key.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"faults.bus: {short(table)} is not a table")
    for key in table:
        if key not in ("seed", "rule", "node"):
            raise ConfigError(
                f"faults.bus.{key}: unknown key; valid keys: ['node', 'rule', 'seed']"
            )
    rules = tuple(
        build(MessageRule, r, "faults.bus.rule")
        for r in array_of_tables(table.get("rule", []), "faults.bus.rule")
    )
    nodes = tuple(
        build(NodeRule, r, "faults.bus.node")
        for r in array_of_tables(table.get("node", []), "faults.bus.node")
    )
    seed = check_value(table.get("seed", default_seed), (int,), "faults.bus.seed")
    if seed < 0:
        raise ConfigError(f"faults.bus.seed: {seed} must be >= 0")
    return BusFaults(rules, nodes, seed)


def load_bus_faults(path: str, *, default_seed: int = 0) -> BusFaults:
    """The ``[faults.bus]`` table of TOML file ``path`` (or its top-level ``[bus]`` table)."""
    data = read_toml(path, "bus faults file")
    faults = data.get("faults", data)
    table = faults.get("bus", {}) if isinstance(faults, dict) else faults
    return parse_bus_faults(table, default_seed=default_seed)


class FaultInjectingBus(can.BusABC):
    """Wraps ``inner`` and applies ``faults`` to what node ``role`` sends.

    Receiving passes straight through. A helper thread (started with the first delayed frame, or
    at once for a babbling node) sends what is due later; ``shutdown()`` stops it and shuts
    ``inner``.
    """

    def __init__(self, inner: can.BusABC, faults: BusFaults, role: str, **kwargs: Any) -> None:
        if role not in NODES:
            raise ConfigError(f"fault role {role!r} is not one of {list(NODES)}")
        self.inner = inner
        self.faults = faults
        self.role = role
        self._seed = faults.seed
        self._rng = np.random.default_rng([faults.seed, NODES.index(role)])  # babble data
        # one generator per message: what is injected into ThrustCmd depends only on how many
        # ThrustCmd went before, not on wall-clock heartbeats sent while the nodes start up
        self._rngs: dict[int, np.random.Generator] = {}
        self._db = codec.load()
        self._sent_per_message: dict[int, int] = defaultdict(int)
        self._frames_sent = 0
        self._held: dict[int, can.Message] = {}
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._seq = 0
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self.counts: dict[str, int] = defaultdict(int)
        self._node = next((n for n in faults.nodes if n.node == role), None)
        # the helper thread sends delayed frames and babble: started only when either is needed
        self._thread: threading.Thread | None = None
        if self._node is not None and self._node.babble_message:
            self._start_worker()
        self.channel_info = f"faults({role}) over {inner.channel_info}"
        super().__init__(channel=getattr(inner, "channel", None), **kwargs)  # type: ignore[arg-type]

    def _start_worker(self) -> None:
        self._thread = threading.Thread(
            target=self._worker, name=f"faults-{self.role}", daemon=True
        )
        self._thread.start()

    def _rules_for(self, frame_id: int) -> list[MessageRule]:
        name = self._db._by_id.get(frame_id)
        label = name.name if name is not None else None
        return [r for r in self.faults.rules if r.message in ("*", label)]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        node = self._node
        self._frames_sent += 1
        if node is not None and 0 <= node.crash_after_frames < self._frames_sent:
            os.kill(os.getpid(), signal.SIGKILL)  # a real crash: no clean-up, no goodbye
        if node is not None and 0 <= node.silent_after_frames < self._frames_sent:
            self.counts["silenced"] += 1
            return
        n = self._sent_per_message[msg.arbitration_id]
        self._sent_per_message[msg.arbitration_id] = n + 1
        rng = self._rngs.get(msg.arbitration_id)
        if rng is None:
            rng = np.random.default_rng([self._seed, NODES.index(self.role), msg.arbitration_id])
            self._rngs[msg.arbitration_id] = rng
        out = [msg]
        delay = 0.0
        for rule in self._rules_for(msg.arbitration_id):
            if not rule.active(n):
                continue
            if rule.drop_rate and rng.random() < rule.drop_rate:
                self.counts["dropped"] += 1
                return
            if rule.corrupt_rate and rng.random() < rule.corrupt_rate:
                data = bytearray(msg.data)
                bit = int(rng.integers(0, 8 * len(data)))
                data[bit // 8] ^= 1 << (bit % 8)
                out = [_copy(msg, bytes(data))]
                self.counts["corrupted"] += 1
            if rule.duplicate_rate and rng.random() < rule.duplicate_rate:
                out = [*out, _copy(out[0], bytes(out[0].data))]
                self.counts["duplicated"] += 1
            if (
                rule.reorder_rate
                and msg.arbitration_id not in self._held
                and rng.random() < rule.reorder_rate
            ):
                self._held[msg.arbitration_id] = out[0]
                self.counts["reordered"] += 1
                return
            delay += rule.delay_s + (rng.random() * rule.jitter_s if rule.jitter_s else 0)
        held = self._held.pop(msg.arbitration_id, None)
        if held is not None:
            out.append(held)  # the held frame goes out after the one that overtook it
        if delay > 0:
            self.counts["delayed"] += 1
            if self._thread is None:
                self._start_worker()
            with self._cond:
                for m in out:
                    self._seq += 1
                    heapq.heappush(self._delayed, (time.monotonic() + delay, self._seq, m))
                self._cond.notify()
            return
        for m in out:
            self.inner.send(m, timeout)

    def _worker(self) -> None:
        node = self._node
        babble = node if node is not None and node.babble_message else None
        next_babble = time.monotonic()
        babble_id = (
            self._db.frame_id(babble.babble_message)
            if babble is not None and babble.babble_message
            else 0
        )
        while not self._stop.is_set():
            with self._cond:
                now = time.monotonic()
                due = [
                    heapq.heappop(self._delayed)
                    for _ in range(len(self._delayed))
                    if self._delayed and self._delayed[0][0] <= now
                ]
                wait = 0.05
                if self._delayed:
                    wait = min(wait, max(0.0, self._delayed[0][0] - now))
                if babble and self._frames_sent >= babble.babble_after_frames:
                    wait = min(wait, max(0.0, next_babble - now))
                if not due:
                    self._cond.wait(wait)
            for _, _, m in due:
                self._safe_send(m)
            if (
                babble
                and self._frames_sent >= babble.babble_after_frames
                and time.monotonic() >= next_babble
            ):
                data = bytes(self._rng.integers(0, 256, 8, dtype=np.uint8))
                self._safe_send(
                    can.Message(
                        arbitration_id=babble_id,
                        data=data,
                        is_extended_id=False,
                        timestamp=time.time(),
                    )
                )
                self.counts["babbled"] += 1
                next_babble += 1.0 / babble.babble_rate_hz
                if time.monotonic() - next_babble > 0.5:  # fell far behind: do not burst
                    next_babble = time.monotonic()

    def _safe_send(self, msg: can.Message) -> None:
        try:
            self.inner.send(msg)
        except can.CanError:
            self.counts["send_errors"] += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(1.0)
        super().shutdown()
        self.inner.shutdown()


def _copy(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id,
        data=data,
        is_extended_id=msg.is_extended_id,
        timestamp=msg.timestamp,
        channel=msg.channel,
    )
