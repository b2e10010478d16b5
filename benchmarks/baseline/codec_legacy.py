# mypy: ignore-errors
# (a verbatim copy of the previous codec, kept as the benchmark's baseline)
"""The codec as it was before the compiled one: cantools encode/decode per frame, crccheck's CRC.

Kept verbatim (only this docstring, the DBC path and its formatting differ) as the baseline of
``benchmarks/codec.py``; nothing in the product imports it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import cantools
from cantools.autosar.end_to_end import compute_profile2_crc
from cantools.database.errors import DecodeError as CantoolsDecodeError
from cantools.database.errors import EncodeError as CantoolsEncodeError

from protocol.errors import DecodeError, E2EError, EncodeError, UnknownFrameError

if TYPE_CHECKING:
    from cantools.database.can import Database, Message, Signal

DBC_PATH = Path(__file__).resolve().parents[2] / "protocol" / "shield_hil.dbc"
CRC_SIGNAL = "E2E_CRC"
COUNTER_SIGNAL = "E2E_Counter"
COUNTER_MODULO = 16
STEP16_MODULO = 1 << 16
DEFAULT_MAX_COUNTER_JUMP = 3

SignalValue = float | int | str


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


@dataclass(frozen=True)
class Decoded:
    """A decoded frame: message name, physical signal values (choices as names), receive time."""

    name: str
    signals: dict[str, SignalValue]
    timestamp: float
    frame_id: int


@dataclass(frozen=True)
class _Spec:
    lo: float
    hi: float
    unit: str
    choices: frozenset[str] | None
    lo_text: str
    hi_text: str


def _spec(signal: Signal) -> _Spec:
    slack = abs(signal.conversion.scale) / 2 if signal.conversion.scale else 0.0
    lo = -math.inf if signal.minimum is None else signal.minimum - slack
    hi = math.inf if signal.maximum is None else signal.maximum + slack
    choices = frozenset(str(c) for c in signal.choices.values()) if signal.choices else None
    return _Spec(lo, hi, signal.unit or "", choices, str(signal.minimum), str(signal.maximum))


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
    """The DBC loaded once, with lookups by name and id and the E2E configuration.

    :param path: the DBC file; defaults to ``protocol/shield_hil.dbc``.
    """

    def __init__(self, path: Path = DBC_PATH) -> None:
        self.path = Path(path)
        self.db: Database = cantools.database.load_file(str(self.path), strict=True)
        self._by_name: dict[str, Message] = {m.name: m for m in self.db.messages}
        self._by_id: dict[int, Message] = {m.frame_id: m for m in self.db.messages}
        self.info: dict[str, MessageInfo] = {m.name: self._info(m) for m in self.db.messages}
        # per signal: (min, max, slack of half a scale step, unit, choice names or None)
        self._specs: dict[str, dict[str, _Spec]] = {
            m.name: {sig.name: _spec(sig) for sig in m.signals} for m in self.db.messages
        }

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
            known = ", ".join(f"0x{i:03X}" for i in sorted(self._by_id))
            raise UnknownFrameError(
                f"unknown CAN id 0x{frame_id:03X}; the DBC defines {known}"
            ) from None

    def frame_id(self, name: str) -> int:
        return self.message(name).frame_id

    # -- encoding ---------------------------------------------------------------------------

    def encode(self, name: str, signals: Mapping[str, SignalValue], *, counter: int = 0) -> bytes:
        """Encode physical ``signals`` of message ``name`` to its 8 data bytes.

        E2E-protected messages get ``counter`` and their CRC; callers never pass them.

        :raises EncodeError: a signal is missing, unknown, or outside its DBC range.
        """
        message = self.message(name)
        info = self.info[name]
        values = dict(signals)
        if info.protected:
            for reserved in (CRC_SIGNAL, COUNTER_SIGNAL):
                if reserved in values:
                    raise EncodeError(f"{name}.{reserved} is set by the codec, do not pass it")
            values[CRC_SIGNAL] = 0
            values[COUNTER_SIGNAL] = counter % COUNTER_MODULO
        self._check_encode_values(message, values)
        try:
            data = bytearray(message.encode(values, strict=False, padding=False))
        except (CantoolsEncodeError, OverflowError, ValueError, KeyError) as err:
            raise EncodeError(f"cannot encode {name}: {err}") from err
        if info.protected:
            assert info.data_id_list is not None
            data[0] = self._crc(data, info.data_id_list)
        return bytes(data)

    def _check_encode_values(self, message: Message, values: dict[str, SignalValue]) -> None:
        active = self._active_signals(message, values)
        known = {s.name for s in message.signals}
        unknown = sorted(set(values) - known)
        if unknown:
            raise EncodeError(
                f"{message.name} has no signal {unknown[0]!r}; its signals are {sorted(known)}"
            )
        specs = self._specs[message.name]
        for signal in active:
            if signal.name not in values:
                raise EncodeError(f"{message.name}.{signal.name} is required for encoding")
            value = values[signal.name]
            spec = specs[signal.name]
            if spec.choices is not None and isinstance(value, str):
                if value not in spec.choices:
                    raise EncodeError(
                        f"{message.name}.{signal.name} = {value!r} is not one of "
                        f"{[str(c) for c in signal.choices.values()]}"
                    )
                continue
            if not isinstance(value, int | float):
                raise EncodeError(f"{message.name}.{signal.name} = {value!r} is not a number")
            if not spec.lo <= value <= spec.hi:  # also false for NaN
                if not math.isfinite(float(value)):
                    raise EncodeError(f"{message.name}.{signal.name} = {value!r} is not finite")
                self._range_error(message.name, signal.name, spec, float(value), EncodeError)
            elif spec.choices is not None and int(value) not in signal.choices:
                raise EncodeError(
                    f"{message.name}.{signal.name} = {value!r} is not one of "
                    f"{sorted(signal.choices)}"
                )

    @staticmethod
    def _range_error(
        name: str, signal: str, spec: _Spec, value: float, error: type[EncodeError | DecodeError]
    ) -> None:
        unit = f" {spec.unit}" if spec.unit else ""
        raise error(
            f"{name}.{signal} = {value!r}{unit} is outside its range "
            f"[{spec.lo_text}, {spec.hi_text}]{unit}"
        )

    @staticmethod
    def _active_signals(message: Message, values: Mapping[str, SignalValue]) -> list[Signal]:
        """The signals present in a frame: plain ones, the multiplexer and the selected group."""
        active: list[Signal] = []
        for signal in message.signals:
            if signal.multiplexer_ids is None:
                active.append(signal)
        for mux in (s for s in message.signals if s.is_multiplexer):
            raw = values.get(mux.name)
            if isinstance(raw, str) and mux.choices:
                lookup = {str(v): k for k, v in mux.choices.items()}
                if raw not in lookup:
                    raise EncodeError(
                        f"{message.name}.{mux.name} = {raw!r} is not one of {sorted(lookup)}"
                    )
                raw = lookup[raw]
            if raw is None:
                continue
            active.extend(
                s
                for s in message.signals
                if s.multiplexer_signal == mux.name
                and s.multiplexer_ids
                and int(raw) in s.multiplexer_ids
            )
        return active

    @staticmethod
    def _crc(data: bytes | bytearray, data_id_list: tuple[int, ...]) -> int:
        crc = compute_profile2_crc(bytes(data), data_id_list[data[1] & 0xF])
        assert crc is not None
        return int(crc)

    # -- decoding ---------------------------------------------------------------------------

    def decode(self, frame_id: int, data: bytes | bytearray, *, timestamp: float = 0.0) -> Decoded:
        """Decode a frame to physical values, checking length, range and E2E CRC.

        :raises UnknownFrameError: the id is not in the DBC.
        :raises DecodeError: wrong length, bad multiplexer value, or a value outside its range.
        :raises E2EError: the CRC of a protected message does not match.
        """
        message = self.message_by_id(frame_id)
        info = self.info[message.name]
        if len(data) != message.length:
            raise DecodeError(
                f"{message.name} (0x{frame_id:03X}) must have {message.length} data bytes, "
                f"got {len(data)}"
            )
        if info.protected:
            assert info.data_id_list is not None
            expected = self._crc(data, info.data_id_list)
            if data[0] != expected:
                raise E2EError(
                    f"{message.name}: E2E CRC 0x{data[0]:02X} does not match 0x{expected:02X}"
                )
        try:
            raw = message.decode(bytes(data), decode_choices=True, scaling=True)
        except (CantoolsDecodeError, ValueError, KeyError) as err:
            raise DecodeError(f"cannot decode {message.name} (0x{frame_id:03X}): {err}") from err
        signals: dict[str, SignalValue] = {}
        specs = self._specs[message.name]
        for signal_name, value in raw.items():
            spec = specs[signal_name]
            if spec.choices is not None:
                if isinstance(value, int | float):
                    raise DecodeError(
                        f"{message.name}.{signal_name} = {value!r} is not one of "
                        f"{sorted(spec.choices)}"
                    )
                signals[signal_name] = str(value)
                continue
            assert isinstance(value, int | float)
            if not spec.lo <= value <= spec.hi:
                self._range_error(message.name, signal_name, spec, float(value), DecodeError)
            signals[signal_name] = value
        return Decoded(message.name, signals, timestamp, frame_id)


@functools.cache
def load(path: Path = DBC_PATH) -> ProtocolDatabase:
    """The protocol database, loaded once per path."""
    return ProtocolDatabase(path)


class Transmitter:
    """Encodes frames for one sending node and keeps its E2E alive counters.

    :param db: the protocol database (default: :func:`load`).
    """

    def __init__(self, db: ProtocolDatabase | None = None) -> None:
        self.db = db or load()
        self._counters: dict[str, int] = {}

    def encode(self, name: str, signals: Mapping[str, SignalValue]) -> tuple[int, bytes]:
        """``(frame_id, data)`` for message ``name``; advances its alive counter if protected."""
        counter = self._counters.get(name, 0)
        data = self.db.encode(name, signals, counter=counter)
        if self.db.info[name].protected:
            self._counters[name] = (counter + 1) % COUNTER_MODULO
        return self.db.frame_id(name), data

    def message(
        self, name: str, signals: Mapping[str, SignalValue], *, timestamp: float = 0.0
    ) -> can.Message:
        """A python-can message (classic CAN, 11-bit id) for ``name``."""
        frame_id, data = self.encode(name, signals)
        return can.Message(
            arbitration_id=frame_id, data=data, is_extended_id=False, timestamp=timestamp
        )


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
    last_error: str = ""
    by_message: dict[str, int] = field(default_factory=dict)

    @property
    def counter_errors(self) -> int:
        """Frames dropped by the alive-counter check (repeated, or jumped too far)."""
        return self.counter_repeats + self.counter_sequence_errors

    @property
    def rejected(self) -> int:
        """Frames dropped for reasons other than E2E: unknown id, malformed, out of range."""
        return self.unknown_id + self.malformed + self.out_of_range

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
            "last_error": self.last_error,
        }


class Receiver:
    """Decodes frames for one receiving node, checking E2E CRC and alive counters.

    The alive counter is checked as AUTOSAR E2E profile 2 does: an increment of 1 is OK; an
    increment up to ``max_counter_jump`` (MaxDeltaCounter) means frames were lost but this one is
    fresh: it is accepted and the loss counted (``counter_jumps``, ``frames_lost``); a repeated
    counter (a replay, a duplicate) or a larger jump (wrong sequence) drops the frame, counted. A
    frame whose CRC fails, or with an unknown id, a wrong length or an out-of-range value is
    dropped and counted. Nothing raises: a garbage frame never stops a receiver.

    :param db: the protocol database (default: :func:`load`).
    :param names: the messages this node listens to; others are ignored (not counted as drops).
        ``None`` accepts every message of the DBC.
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
        if not 1 <= max_counter_jump <= COUNTER_MODULO - 2:
            raise ValueError(
                f"max_counter_jump = {max_counter_jump} is outside [1, {COUNTER_MODULO - 2}]"
            )
        self.max_counter_jump = max_counter_jump
        self._last_counter: dict[int, int] = {}
        self.stats = ReceiveStats()

    def reset_counters(self) -> None:
        """Forget the alive counters (e.g. after a peer restarted on purpose)."""
        self._last_counter.clear()

    def accept(self, msg: can.Message) -> Decoded | None:
        """The decoded frame, or ``None`` when it is ignored or dropped (see :attr:`stats`)."""
        if msg.is_error_frame or msg.is_remote_frame:
            self.stats.ignored += 1
            return None
        frame_id = msg.arbitration_id
        if self._ids is not None and frame_id not in self._ids:
            if msg.is_extended_id or frame_id not in self.db._by_id:
                self.stats.unknown_id += 1
                self.stats.last_error = f"unknown CAN id 0x{frame_id:X}"
            else:
                self.stats.ignored += 1
            return None
        if msg.is_extended_id:
            self.stats.unknown_id += 1
            self.stats.last_error = f"extended CAN id 0x{frame_id:X} is not in the DBC"
            return None
        try:
            decoded = self.db.decode(frame_id, msg.data, timestamp=msg.timestamp)
        except E2EError as err:
            self.stats.crc_errors += 1
            self.stats.last_error = str(err)
            return None
        except UnknownFrameError as err:
            self.stats.unknown_id += 1
            self.stats.last_error = str(err)
            return None
        except DecodeError as err:
            if "outside its range" in str(err) or "is not one of" in str(err):
                self.stats.out_of_range += 1
            else:
                self.stats.malformed += 1
            self.stats.last_error = str(err)
            return None
        if self.db.info[decoded.name].protected and not self._counter_ok(decoded):
            return None
        self.stats.accepted += 1
        self.stats.by_message[decoded.name] = self.stats.by_message.get(decoded.name, 0) + 1
        return decoded

    def _counter_ok(self, decoded: Decoded) -> bool:
        counter = int(decoded.signals[COUNTER_SIGNAL])
        last = self._last_counter.get(decoded.frame_id)
        self._last_counter[decoded.frame_id] = counter
        if last is None:
            return True
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            self.stats.counter_repeats += 1
            self.stats.last_error = f"{decoded.name}: alive counter {counter} repeated"
            return False
        if delta > self.max_counter_jump:
            self.stats.counter_sequence_errors += 1
            self.stats.last_error = (
                f"{decoded.name}: alive counter jumped from {last} to {counter} "
                f"(more than {self.max_counter_jump})"
            )
            return False
        if delta > 1:
            self.stats.counter_jumps += 1
            self.stats.frames_lost += delta - 1
        return True
