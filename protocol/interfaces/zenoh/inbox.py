"""The receive side of a :class:`~protocol.interfaces.zenoh.bus.ZenohBus`: what is let in, and
what waits for ``recv``.

A sample from zenoh is checked against the sender binding (a frame on an owned id sent by
another node is refused and counted, :mod:`~protocol.interfaces.zenoh.binding`) and put in a
bounded queue; beyond ``size`` frames a new one is shed and counted, never blocking zenoh's
thread. Payloads are decoded only when ``recv`` takes them; a malformed one is dropped with a
warning. Thread-safe: zenoh delivers from its own threads.
"""

from __future__ import annotations

import logging
import queue
import threading

import can
import zenoh

from protocol.errors import BusError
from protocol.interfaces.zenoh.binding import SenderBinding
from protocol.interfaces.zenoh.wire import decode_frame, frame_id, sender_of

LOG = logging.getLogger(__name__)


class Inbox:
    """Frames (payloads, or the bus's own echoed messages) waiting for ``recv``.

    :param size: frames held at most (``rx_queue_size``).
    :param channel: the bus's channel (names the sender in a key, stamps decoded frames).
    :param binding: who may send which id (``None``: everyone).
    :param key: the bus's key, to name it in a warning.
    """

    def __init__(
        self, size: int, channel: str, binding: SenderBinding | None, key: str = ""
    ) -> None:
        self.maxsize = size
        self.channel = channel
        self.key = key or channel
        self._binding = binding
        self._queue: queue.Queue[bytes | can.Message] = queue.Queue(size)
        self._shed = 0
        self._shed_lock = threading.Lock()

    def qsize(self) -> int:
        """Frames waiting now."""
        return self._queue.qsize()

    def put(self, item: bytes | can.Message) -> None:
        """Queue ``item``, or shed it (counted) when the queue is full."""
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._shed_lock:
                self._shed += 1

    def on_sample(self, sample: zenoh.Sample) -> None:
        """A frame from zenoh: refused when its sender does not own its id, else queued."""
        payload = sample.payload.to_bytes()
        if self._binding is not None:
            ident = frame_id(payload)
            if ident is not None:
                node, zid = sender_of(str(sample.key_expr), self.channel)
                if not self._binding.accept(ident[0], ident[1], node, zid):
                    return
        self.put(payload)

    def get(self, timeout: float | None) -> can.Message | None:
        """The next frame within ``timeout`` (``None``: none came, or it was malformed)."""
        try:
            item = self._queue.get(timeout=timeout)
        except queue.Empty:
            return None
        if isinstance(item, can.Message):  # own frame echoed by send()
            return item
        try:
            return decode_frame(item, self.channel)
        except BusError as exc:
            LOG.warning("%s: dropped a malformed frame: %s", self.key, exc)
            return None

    def shed(self) -> int:
        """Frames dropped because the queue was full."""
        with self._shed_lock:
            return self._shed

    def foreign_frames(self) -> dict[str, int]:
        """Frames refused because another node than the id's owner sent them, per message."""
        return {} if self._binding is None else self._binding.counts()

    def foreign_sources(self) -> dict[str, list[str]]:
        """Per message, the sessions (``node/zid``) that sent foreign frames."""
        return {} if self._binding is None else self._binding.sources()
