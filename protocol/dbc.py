"""The one DBC file, loaded once: lookups by name and id, the E2E configuration, the codec.

cantools reads the DBC (and stays the reference the tests compare against); at load every message
is compiled into a :class:`~protocol.layout.MessageLayout` (generated shifts and masks, range checks
on the raw integers), and the messages the DBC marks with ``E2EDataID`` get their AUTOSAR E2E
profile 2 CRC (:mod:`protocol.crc`, table-driven) on encode and checked on decode. This is the only
place that turns physical values into bytes and back. It adds what cantools leaves out: a range
check on decode and the project's own errors (never a bare ``KeyError``).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cantools
from cantools.database.can import Database as CanDatabase

from protocol.crc import profile2_crc, profile2_crc_word
from protocol.errors import ConfigError, DecodeError, E2EError, UnknownFrameError
from protocol.layout import MessageLayout, SignalValue

if TYPE_CHECKING:
    from cantools.database.can import Database, Message

DBC_PATH = Path(__file__).with_name("shield_hil.dbc")
CRC_SIGNAL = "E2E_CRC"
COUNTER_SIGNAL = "E2E_Counter"
COUNTER_MODULO = 16
MEMO_FRAMES = 64  # frames kept decoded for the other receivers of the same frame
STEP16_MODULO = 1 << 16

__all__ = [
    "DBC_PATH",
    "Decoded",
    "MessageInfo",
    "ProtocolDatabase",
    "SignalValue",
    "load",
    "make_decoded",
    "nearest_step",
    "step16",
]


def step16(step: int) -> int:
    """The 16-bit wire form of step ``step`` (steps wrap modulo 65536 on the wire)."""
    return step % STEP16_MODULO


def nearest_step(wire: int, reference: int, modulo: int = STEP16_MODULO) -> int:
    """The full step nearest ``reference`` whose wire form (step modulo ``modulo``) is ``wire``.

    Used for the 16-bit ``Step`` signals and the 4-bit ``ControllerDiag.DiagStep``.
    """
    d = (wire - reference) % modulo
    if d >= modulo // 2:
        d -= modulo
    return reference + d


@dataclass(frozen=True, slots=True)
class Decoded:
    """A decoded frame: message name, physical signal values (choices as names), receive time.

    A frame a :class:`~protocol.e2e.Receiver` accepts may be the same object (and ``signals`` the
    same dict) for every receiver of that frame: read the signals, copy them to change them."""

    name: str
    signals: dict[str, SignalValue]
    timestamp: float
    frame_id: int


_new_object = object.__new__
_slots: dict[str, Any] = dict(vars(Decoded))  # the slots' member descriptors
_set_name = _slots["name"].__set__
_set_signals = _slots["signals"].__set__
_set_timestamp = _slots["timestamp"].__set__
_set_frame_id = _slots["frame_id"].__set__


def make_decoded(
    name: str, signals: dict[str, SignalValue], timestamp: float, frame_id: int
) -> Decoded:
    """``Decoded(name, signals, timestamp, frame_id)``, built at half the cost of the frozen
    dataclass's ``__init__`` (the receivers' hot path; the same object in every respect)."""
    d: Decoded = _new_object(Decoded)
    _set_name(d, name)
    _set_signals(d, signals)
    _set_timestamp(d, timestamp)
    _set_frame_id(d, frame_id)
    return d


@dataclass(frozen=True)
class MessageInfo:
    """What the DBC says of one message, in the form the codec needs it."""

    name: str
    frame_id: int
    length: int
    senders: tuple[str, ...]
    cycle_time_ms: int | None
    data_id_list: tuple[int, ...] | None
    emulator_only: bool
    signals: tuple[str, ...]

    @property
    def protected(self) -> bool:
        return self.data_id_list is not None


class ProtocolDatabase:
    """The DBC loaded once, with lookups by name and id, the E2E configuration and the codec.

    :param path: the DBC file; defaults to ``protocol/shield_hil.dbc``.
    """

    def __init__(self, path: Path = DBC_PATH) -> None:
        self.path = Path(path)
        db = cantools.database.load_file(str(self.path), strict=True)
        if not isinstance(db, CanDatabase):
            raise ConfigError(f"{self.path} is not a CAN database (DBC)")
        self.db: Database = db
        self._by_name: dict[str, Message] = {m.name: m for m in self.db.messages}
        self._by_id: dict[int, Message] = {m.frame_id: m for m in self.db.messages}
        self.info: dict[str, MessageInfo] = {m.name: self._info(m) for m in self.db.messages}
        self.layouts: dict[str, MessageLayout] = {m.name: self._layout(m) for m in self.db.messages}
        #: per frame id: (name, length, layout, DataIDList as bytes or None)
        self.by_id: dict[int, tuple[str, int, MessageLayout, bytes | None]] = {
            m.frame_id: (m.name, m.length, self.layouts[m.name], self._data_ids(m.name))
            for m in self.db.messages
        }
        #: frames that passed the CRC and the range checks, decoded (the first time stamp), keyed by
        #: ``word << 11 | frame_id`` (the data as a little-endian integer, the 11-bit id): every
        #: receiver of this database shares it, so a frame delivered to several receivers is
        #: decoded once. Decoding is a pure function of id and bytes; the checks that depend on a
        #: receiver (plausibility, alive counter) run in each receiver. At most
        #: :data:`MEMO_FRAMES` entries; the values are shared: read them, never change them.
        self.decoded_memo: dict[int, Decoded] = {}

    @staticmethod
    def _attribute(message: Message, name: str) -> Any:
        attributes = message.dbc.attributes if message.dbc is not None else {}
        return attributes[name].value if name in attributes else None

    def _info(self, message: Message) -> MessageInfo:
        data_id = self._attribute(message, "E2EDataID")
        data_ids = None
        if data_id:
            # DataIDList[i] = E2EDataID*16 + i: unique over every protected message and counter
            data_ids = tuple(((int(data_id) & 0xF) << 4) | i for i in range(COUNTER_MODULO))
        emulator_only = self._attribute(message, "EmulatorOnly") in (1, "Yes")
        return MessageInfo(
            name=message.name,
            frame_id=message.frame_id,
            length=message.length,
            senders=tuple(message.senders),
            cycle_time_ms=message.cycle_time,
            data_id_list=data_ids,
            emulator_only=emulator_only,
            signals=tuple(s.name for s in message.signals),
        )

    def _layout(self, message: Message) -> MessageLayout:
        if not self.info[message.name].protected:
            return MessageLayout(message)
        layout = MessageLayout(
            message, reserved=(CRC_SIGNAL, COUNTER_SIGNAL), counter_signal=COUNTER_SIGNAL
        )
        crc, counter = layout.by_name.get(CRC_SIGNAL), layout.by_name.get(COUNTER_SIGNAL)
        if (
            crc is None
            or (crc.shift, crc.length) != (0, 8)
            or counter is None
            or (counter.shift, counter.length) != (8, 4)
        ):
            raise ConfigError(
                f"{message.name}: E2E profile 2 needs {CRC_SIGNAL} in bits 0..7 and "
                f"{COUNTER_SIGNAL} in bits 8..11"
            )
        return layout

    def _data_ids(self, name: str) -> bytes | None:
        ids = self.info[name].data_id_list
        return None if ids is None else bytes(ids)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def message(self, name: str) -> Message:
        """The cantools message called ``name``; :class:`UnknownFrameError` lists valid names."""
        try:
            return self._by_name[name]
        except KeyError:
            raise UnknownFrameError(
                f"unknown message {name!r}; the DBC defines {sorted(self._by_name)}"
            ) from None

    def message_by_id(self, frame_id: int) -> Message:
        try:
            return self._by_id[frame_id]
        except KeyError:
            raise self._unknown_id(frame_id) from None

    def _unknown_id(self, frame_id: int) -> UnknownFrameError:
        known = ", ".join(f"0x{i:03X}" for i in sorted(self._by_id))
        return UnknownFrameError(f"unknown CAN id 0x{frame_id:03X}; the DBC defines {known}")

    def frame_id(self, name: str) -> int:
        return self.message(name).frame_id

    # -- encoding and decoding ----------------------------------------------------------------

    def encode(self, name: str, signals: Mapping[str, SignalValue], *, counter: int = 0) -> bytes:
        """Encode physical ``signals`` of message ``name`` to its data bytes.

        E2E-protected messages get ``counter`` and their CRC; callers never pass them.

        :raises EncodeError: a signal is missing, unknown, or outside its DBC range.
        """
        layout = self.layouts.get(name)
        if layout is None:
            self.message(name)  # raises UnknownFrameError naming the valid messages
            raise AssertionError(name)
        word = layout.pack(signals, counter)
        ids = self.by_id[self._by_name[name].frame_id][3]
        if ids is not None:
            word |= self._crc_word(word, layout.length, ids[counter % COUNTER_MODULO])
        return word.to_bytes(layout.length, "little")

    @staticmethod
    def _crc_word(word: int, length: int, data_id: int) -> int:
        if length == 8:
            return profile2_crc_word(word, data_id)
        return profile2_crc(word.to_bytes(length, "little"), data_id)

    @staticmethod
    def _crc(data: bytes | bytearray, data_id_list: tuple[int, ...] | bytes) -> int:
        """The profile 2 CRC of ``data`` for its counter (low nibble of byte 1)."""
        return profile2_crc(data, data_id_list[data[1] & 0xF])

    def decode(self, frame_id: int, data: bytes | bytearray, *, timestamp: float = 0.0) -> Decoded:
        """Decode a frame to physical values, checking length, range and E2E CRC.

        :raises UnknownFrameError: the id is not in the DBC.
        :raises DecodeError: wrong length, bad multiplexer value, or a value outside its range.
        :raises E2EError: the CRC of a protected message does not match.
        """
        entry = self.by_id.get(frame_id)
        if entry is None:
            raise self._unknown_id(frame_id)
        name, length, layout, ids = entry
        if len(data) != length:
            raise DecodeError(
                f"{name} (0x{frame_id:03X}) must have {length} data bytes, got {len(data)}"
            )
        word = int.from_bytes(data, "little")
        if ids is not None:
            expected = self._crc_word(word, length, ids[data[1] & 0xF])
            if data[0] != expected:
                raise E2EError(f"{name}: E2E CRC 0x{data[0]:02X} does not match 0x{expected:02X}")
        signals = layout.unpack(word)
        if signals is None:
            raise layout.explain(data, frame_id)
        return Decoded(name, signals, timestamp, frame_id)


@functools.cache
def load(path: Path = DBC_PATH) -> ProtocolDatabase:
    """The protocol database, loaded once per path."""
    return ProtocolDatabase(path)
