"""E2E session state: the sender's alive counters and the receiver's checks (AUTOSAR profile 2).

A :class:`Transmitter` encodes a node's frames and advances one alive counter per protected
message; a :class:`Receiver` decodes the frames a node subscribes to (only those), checks CRC and
counter, and counts what it drops. Both use the compiled codec of :mod:`protocol.dbc`.

Length: the sender, the receiver and the drop counts are one E2E session; the receiver's hot path
stays inline (every frame of every node goes through it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import can

from protocol.crc import TABLE2, profile2_crc_word
from protocol.dbc import (
    COUNTER_MODULO,
    COUNTER_SIGNAL,
    MEMO_FRAMES,
    Decoded,
    ProtocolDatabase,
    SignalValue,
    load,
    make_decoded,
)
from protocol.errors import DecodeError
from protocol.layout import MessageLayout

DEFAULT_MAX_COUNTER_JUMP = 3

_new_object = object.__new__
_Message = can.Message
# the slots python-can's Message.__init__ sets (python-can 4.x); another set: use __init__
_MESSAGE_SLOTS = frozenset(
    (
        "arbitration_id", "bitrate_switch", "channel", "data", "dlc", "error_state_indicator",
        "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame", "is_rx", "timestamp",
    )
)  # fmt: skip


def new_message(frame_id: int, data: bytes, timestamp: float = 0.0) -> can.Message:
    """``can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
    timestamp=timestamp)``, every attribute set as its ``__init__`` sets it, at less than half
    the cost (a node builds one per frame it sends)."""
    m: can.Message = _new_object(_Message)
    m.timestamp = timestamp
    m.arbitration_id = frame_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    m.data = bytearray(data)
    m.dlc = len(data)
    return m


def _message_by_init(frame_id: int, data: bytes, timestamp: float = 0.0) -> can.Message:
    return can.Message(
        arbitration_id=frame_id, data=data, is_extended_id=False, timestamp=timestamp
    )


if frozenset(getattr(can.Message, "__slots__", ())) - {"__weakref__"} != _MESSAGE_SLOTS:
    new_message = _message_by_init  # a python-can whose Message differs


class Transmitter:
    """Encodes frames for one sending node and keeps its E2E alive counters.

    :param db: the protocol database (default: :func:`~protocol.dbc.load`).
    """

    def __init__(self, db: ProtocolDatabase | None = None) -> None:
        self.db = db or load()
        self._counters: dict[str, int] = {}
        self._entries: dict[str, tuple[int, MessageLayout, bytes | None]] = {}

    def encode(self, name: str, signals: Mapping[str, SignalValue]) -> tuple[int, bytes]:
        """``(frame_id, data)`` for message ``name``; advances its alive counter if protected."""
        entry = self._entries.get(name)
        if entry is None:
            entry = self._entries[name] = self._entry(name)
        frame_id, layout, ids = entry
        if ids is None:
            return frame_id, layout.pack(signals).to_bytes(layout.length, "little")
        counter = self._counters.get(name, 0)
        word = layout.pack(signals, counter)
        if layout.length == 8:
            word |= profile2_crc_word(word, ids[counter])
        else:
            word |= self.db._crc_word(word, layout.length, ids[counter])
        self._counters[name] = (counter + 1) % COUNTER_MODULO
        return frame_id, word.to_bytes(layout.length, "little")

    def _entry(self, name: str) -> tuple[int, MessageLayout, bytes | None]:
        frame_id = self.db.frame_id(name)  # raises UnknownFrameError naming the valid messages
        _, _, layout, ids = self.db.by_id[frame_id]
        return frame_id, layout, ids

    def message(
        self, name: str, signals: Mapping[str, SignalValue], *, timestamp: float = 0.0
    ) -> can.Message:
        """A python-can message (classic CAN, 11-bit id) for ``name``."""
        frame_id, data = self.encode(name, signals)
        return new_message(frame_id, data, timestamp)


@dataclass
class ReceiveStats:
    """Counts of what a :class:`Receiver` accepted, ignored and dropped (and why)."""

    accepted: int = 0
    ignored: int = 0
    crc_errors: int = 0
    counter_repeats: int = 0
    counter_jumps: int = 0
    counter_sequence_errors: int = 0
    frames_lost: int = 0
    unknown_id: int = 0
    malformed: int = 0
    out_of_range: int = 0
    implausible: int = 0
    last_error: str = ""
    by_message: dict[str, int] = field(default_factory=dict)

    @property
    def counter_errors(self) -> int:
        """Frames dropped by the alive-counter check (repeated, or jumped too far)."""
        return self.counter_repeats + self.counter_sequence_errors

    @property
    def rejected(self) -> int:
        """Frames dropped for reasons other than E2E: unknown id, malformed, out of range."""
        return self.unknown_id + self.malformed + self.out_of_range + self.implausible

    @property
    def dropped(self) -> int:
        return self.crc_errors + self.counter_errors + self.rejected

    def as_dict(self) -> dict[str, int | str]:
        return {
            "accepted": self.accepted,
            "ignored": self.ignored,
            "dropped": self.dropped,
            "crc_errors": self.crc_errors,
            "counter_repeats": self.counter_repeats,
            "counter_jumps": self.counter_jumps,
            "counter_sequence_errors": self.counter_sequence_errors,
            "frames_lost": self.frames_lost,
            "unknown_id": self.unknown_id,
            "malformed": self.malformed,
            "out_of_range": self.out_of_range,
            "implausible": self.implausible,
            "last_error": self.last_error,
        }


class Receiver:
    """Decodes frames for one receiving node, checking E2E CRC and alive counters.

    The alive counter is checked as AUTOSAR E2E profile 2 does: an increment of 1 is OK; an
    increment up to ``max_counter_jump`` (MaxDeltaCounter) means frames were lost but this one is
    fresh: it is accepted and the loss counted (``counter_jumps``, ``frames_lost``); a repeated
    counter (a replay, a duplicate) or a larger jump (wrong sequence, a stale frame) drops the
    frame, counted. The counter state moves only on an accepted frame: a dropped frame never makes
    the next genuine one look out of sequence. After an outage longer than the window, the sender's
    stream is accepted again as soon as its counter re-enters the window (within 16 frames);
    :meth:`reset_counters` forgets the state at once. A replay older than 16 - MaxDeltaCounter
    frames can land in the window of the 4-bit counter; the nodes' ``Step`` check is what rejects
    it. A frame whose CRC fails, or with an unknown id, a wrong length or an out-of-range value is
    dropped and counted. Nothing raises: a garbage frame never stops a receiver.

    A node may add what only it can check to a message (:attr:`plausible`, e.g. "a command is for a
    step this rig has run"); that check runs before the counter's, so a garbage frame that passed
    the CRC by chance (1 in 256) is dropped without moving the counter state either.

    :param db: the protocol database (default: :func:`~protocol.dbc.load`).
    :param names: the messages this node listens to; only these are decoded, others are ignored
        (not counted as drops). ``None`` accepts every message of the DBC.
    :param max_counter_jump: largest accepted counter increment (AUTOSAR's MaxDeltaCounter).
        The default 3 accepts a fresh frame after up to two lost ones — three lost periods in a
        row trip the rig's watchdog anyway; 1 drops the frame after any loss.
    """

    def __init__(
        self,
        db: ProtocolDatabase | None = None,
        names: Iterable[str] | None = None,
        *,
        max_counter_jump: int = DEFAULT_MAX_COUNTER_JUMP,
    ) -> None:
        self.db = db or load()
        if names is not None:
            names = set(names)
            for name in names:
                self.db.message(name)  # raises UnknownFrameError for a typo
        self._ids = None if names is None else {self.db.frame_id(n) for n in names}
        self._subscribed = {
            fid: entry
            for fid, entry in self.db.by_id.items()
            if self._ids is None or fid in self._ids
        }
        if not 1 <= max_counter_jump <= COUNTER_MODULO - 2:
            raise ValueError(
                f"max_counter_jump = {max_counter_jump} is outside [1, {COUNTER_MODULO - 2}]"
            )
        self.max_counter_jump = max_counter_jump
        self._last_counter: dict[int, int] = {}
        self.plausible: dict[str, Callable[[Mapping[str, SignalValue]], bool]] = {}
        self.stats = ReceiveStats()
        self._memo = self.db.decoded_memo

    def reset_counters(self) -> None:
        """Forget the alive counters (e.g. after a peer restarted on purpose)."""
        self._last_counter.clear()

    def accept(self, msg: can.Message) -> Decoded | None:
        """The decoded frame, or ``None`` when it is ignored or dropped (see :attr:`stats`).

        CRC, unpacking and range checks are pure functions of the id and the bytes: a frame this
        database has already decoded for another receiver (the bench and every node that
        subscribes get the same frame) is taken from :attr:`ProtocolDatabase.decoded_memo`, with
        the same result (the same frozen :class:`Decoded` when the time stamp is the same too);
        plausibility and the alive counter are this receiver's own checks.
        """
        frame_id = msg.arbitration_id
        entry = self._subscribed.get(frame_id)
        if entry is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            self._not_subscribed(msg)
            return None
        name, length, layout, ids = entry
        data = msg.data
        if len(data) != length:
            self.stats.malformed += 1
            self.stats.last_error = (
                f"{name} (0x{frame_id:03X}) must have {length} data bytes, got {len(data)}"
            )
            return None
        word = int.from_bytes(data, "little")
        key = word << 11 | frame_id
        memo = self._memo
        decoded = memo.get(key)
        if decoded is None:  # CRC and unpacking (see the docstring); a failure is counted
            if ids is not None:
                if length == 8:  # profile 2 CRC, inlined (protocol.crc.profile2_crc_word)
                    t = TABLE2
                    crc = t[(word >> 8 & 0xFFFF) ^ 0xFF]
                    crc = t[(word >> 24 & 0xFFFF) ^ crc]
                    crc = t[(word >> 40 & 0xFFFF) ^ crc]
                    crc = t[(word >> 56 | ids[word >> 8 & 0xF] << 8) ^ crc] ^ 0xFF
                else:
                    crc = self.db._crc_word(word, length, ids[word >> 8 & 0xF])
                if word & 0xFF != crc:
                    self._crc_failed(name, data, crc)
                    return None
            signals = layout.unpack_word(word)
            if signals is None:
                self._refused(layout.explain(data, frame_id))
                return None
            decoded = make_decoded(name, signals, msg.timestamp, frame_id)
            if len(memo) >= MEMO_FRAMES:
                memo.clear()
            memo[key] = decoded
        else:
            signals = decoded.signals
            if decoded.timestamp != msg.timestamp:  # the same bytes again, at another time
                decoded = make_decoded(name, signals, msg.timestamp, frame_id)
        if self.plausible:
            check = self.plausible.get(name)
            if check is not None and not check(signals):
                self.stats.implausible += 1
                self.stats.last_error = (
                    f"{name}: implausible for this node ({short_signals(signals)})"
                )
                return None
        stats = self.stats
        if ids is not None:  # the alive counter (protocol profile 2), inlined from _counter_ok
            counter = word >> 8 & 0xF
            last_counter = self._last_counter
            last = last_counter.get(frame_id)
            if last is None or (counter - last) % COUNTER_MODULO != 1:
                if not self._counter_ok(name, frame_id, counter):
                    return None
            else:
                last_counter[frame_id] = counter
        stats.accepted += 1
        by_message = stats.by_message
        by_message[name] = by_message.get(name, 0) + 1
        return decoded

    def _crc_failed(self, name: str, data: bytes | bytearray, crc: int) -> None:
        self.stats.crc_errors += 1
        self.stats.last_error = f"{name}: E2E CRC 0x{data[0]:02X} does not match 0x{crc:02X}"

    def _not_subscribed(self, msg: can.Message) -> None:
        stats = self.stats
        frame_id = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame:
            stats.ignored += 1
        elif msg.is_extended_id:
            stats.unknown_id += 1
            stats.last_error = f"extended CAN id 0x{frame_id:X} is not in the DBC"
        elif frame_id not in self.db.by_id:
            stats.unknown_id += 1
            stats.last_error = str(self.db._unknown_id(frame_id))
        else:
            stats.ignored += 1

    def _refused(self, err: DecodeError) -> None:
        text = str(err)
        if "outside its range" in text or "is not one of" in text:
            self.stats.out_of_range += 1
        else:
            self.stats.malformed += 1
        self.stats.last_error = text

    def _counter_ok(self, name: str, frame_id: int, counter: int) -> bool:
        """AUTOSAR E2E profile 2's counter check; the state moves only when the frame is accepted.

        A repeated counter (delta 0) or one outside the window (delta > MaxDeltaCounter, e.g. a
        stale frame) is dropped without touching the last accepted counter, so a replayed, stale
        or flooded frame can never make the next genuine frame look out of sequence.
        """
        last = self._last_counter.get(frame_id)
        if last is None:
            self._last_counter[frame_id] = counter
            return True
        delta = (counter - last) % COUNTER_MODULO
        if delta == 1:
            self._last_counter[frame_id] = counter
            return True
        stats = self.stats
        if delta == 0:
            stats.counter_repeats += 1
            stats.last_error = f"{name}: alive counter {counter} repeated"
            return False
        if delta > self.max_counter_jump:
            stats.counter_sequence_errors += 1
            stats.last_error = (
                f"{name}: alive counter jumped from {last} to {counter} "
                f"(more than {self.max_counter_jump})"
            )
            return False
        stats.counter_jumps += 1
        stats.frames_lost += delta - 1
        self._last_counter[frame_id] = counter
        return True


def short_signals(signals: Mapping[str, SignalValue], limit: int = 80) -> str:
    """``signals`` as ``k=v`` pairs, cut to ``limit`` characters (for one-line reasons)."""
    text = ", ".join(f"{k}={v}" for k, v in signals.items())
    return text if len(text) <= limit else text[: limit - 3] + "..."


__all__ = ["COUNTER_SIGNAL", "DEFAULT_MAX_COUNTER_JUMP", "ReceiveStats", "Receiver", "Transmitter"]
