"""The receive side of a :class:`~protocol.interfaces.zenoh.bus.ZenohBus`: what is let in, and
what waits for ``recv``.

A sample from zenoh (one frame, or a batch of one sender's frames) is checked against the sender
binding (a sample on any key but a sender's own literal one, or a frame on an owned id sent by
another node, is refused and counted, :mod:`~protocol.interfaces.zenoh.binding`) and put in a
bounded queue; beyond ``size`` samples a new one is shed and its frames counted, never blocking
zenoh's thread. Payloads are decoded only when ``recv`` takes them; a malformed one is dropped
with a warning. Thread-safe: zenoh delivers from its own threads; one thread receives.

The queue is a :class:`queue.SimpleQueue` (C, no condition variable in Python): the hand-over
from zenoh's thread to the receiving one is a single lock release.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading

import can
import zenoh

from protocol.errors import BusError
from protocol.interfaces.zenoh.binding import SenderBinding
from protocol.interfaces.zenoh.wire import decode_frames, frame_ids, is_batch

LOG = logging.getLogger(__name__)


class Inbox:
    """Frames (payloads, or the bus's own echoed messages) waiting for ``recv``.

    :param size: samples held at most (``rx_queue_size``; a sample is one frame or a batch).
    :param channel: the bus's channel (names the sender in a key, stamps decoded frames).
    :param binding: who may send on which key and which id (``None``: anyone, anything).
    :param key: the bus's key, to name it in a warning.
    """

    def __init__(
        self, size: int, channel: str, binding: SenderBinding | None, key: str = ""
    ) -> None:
        self.maxsize = size
        self.channel = channel
        self.key = key or channel
        self._binding = binding
        self._queue: queue.SimpleQueue[bytes | can.Message] = queue.SimpleQueue()
        self._ready: collections.deque[can.Message] = collections.deque()  # rest of a batch
        self._shed = 0
        self._put_lock = threading.Lock()

    def rebind(self, binding: SenderBinding | None) -> None:
        """Check senders against ``binding`` from now on (the bus moved to another mesh)."""
        self._binding = binding

    def qsize(self) -> int:
        """Samples waiting now."""
        return self._queue.qsize()

    def pending(self) -> bool:
        """A frame can be taken now without waiting."""
        return bool(self._ready) or not self._queue.empty()

    def put(self, item: bytes | can.Message) -> None:
        """Queue ``item``, or shed it (its frames counted) when the queue is full."""
        with self._put_lock:
            if self._queue.qsize() < self.maxsize:
                self._queue.put(item)
                return
            self._shed += item[1] if isinstance(item, bytes) and is_batch(item) else 1

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Frames from zenoh: refused when their key is not a sender's own or their sender does
        not own their id, else queued."""
        payload = sample.payload.to_bytes()
        binding = self._binding
        if binding is None:
            self.put(payload)
            return
        key = str(sample.key_expr)
        info = sample.source_info
        source_zid = None if info is None else str(info.source_id.zid)
        ids = frame_ids(payload)
        sender = binding.sender(key, source_zid)
        if sender is None:
            binding.refuse(ids, key, source_zid)
            return
        if ids is not None:
            node, zid = sender
            accept = binding.accept
            verdicts = [accept(ident, ext, node, zid) for ident, ext in ids]
            if not all(verdicts):
                if len(verdicts) > 1 and any(verdicts):  # keep the owned frames of a batch
                    kept = decode_frames(payload, self.channel)
                    for msg, ok in zip(kept, verdicts, strict=True):
                        if ok:
                            self.put(msg)
                return
        self.put(payload)

    def get(self, timeout: float | None) -> can.Message | None:
        """The next frame within ``timeout`` (``None``: none came, or it was malformed)."""
        if self._ready:
            return self._ready.popleft()
        try:
            if timeout is None:
                item = self._queue.get()
            elif timeout <= 0:
                item = self._queue.get_nowait()
            else:
                item = self._queue.get(timeout=timeout)
        except queue.Empty:
            return None
        if isinstance(item, can.Message):  # own frame echoed by send(), or a kept one
            return item
        try:
            frames = decode_frames(item, self.channel)
        except BusError as exc:
            LOG.warning("%s: dropped a malformed frame: %s", self.key, exc)
            return None
        if len(frames) > 1:
            self._ready.extend(frames[1:])
        return frames[0]

    def shed(self) -> int:
        """Frames dropped because the queue was full."""
        with self._put_lock:
            return self._shed

    def foreign_frames(self) -> dict[str, int]:
        """Frames refused because their key was not their sender's or another node than the id's
        owner sent them, per message."""
        return {} if self._binding is None else self._binding.counts()

    def foreign_sources(self) -> dict[str, list[str]]:
        """Per message, the sessions (``node/zid``, or the foreign key) that sent foreign
        frames."""
        return {} if self._binding is None else self._binding.sources()
