"""The compiled codec: per-message packers and unpackers generated from the DBC at load.

For every message, :func:`compile_message` reads cantools' description of its signals once and
generates plain Python functions that pack physical values into the 64-bit little-endian word of
the frame and back with shifts and masks, checking each signal's *raw* integer against the range
the DBC gives (for a choice signal: against its choices). A multiplexed message gets one pair of
functions per multiplexer value. The generated code is the fast path; a generic path over the same
field descriptions explains every refusal in one sentence (missing, unknown, not a number, not
finite, outside the range, not a choice) and encodes what the fast path does not take (values of
another multiplexer group passed along are ignored, as cantools does).

Supported layouts (checked at load, :class:`~protocol.errors.ConfigError` otherwise): classic CAN
frames of up to 8 bytes, little-endian integer signals, at most one multiplexer per message.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from cantools.database.conversion import IdentityConversion, LinearConversion

from protocol.errors import ConfigError, DecodeError, EncodeError

if TYPE_CHECKING:
    from cantools.database.can import Message, Signal

SignalValue = float | int | str
Packer = Callable[[Mapping[str, SignalValue], int], "int | None"]
Unpacker = Callable[[int], "dict[str, SignalValue] | None"]
_EXPECTED = (KeyError, TypeError, ValueError, OverflowError)


@dataclass(frozen=True)
class Field:
    """One signal as the compiled codec sees it: where its raw integer lives, what it means."""

    name: str
    shift: int
    length: int
    signed: bool
    raw_lo: int
    raw_hi: int
    to_raw: Callable[[float], int | float]  # cantools' own numeric scaled -> raw rule
    conversion: Any  # cantools' numeric conversion (under the choices)
    scale: float
    offset: float
    identity: bool
    choices: Mapping[int, str] | None
    inverse: Mapping[str, int] | None
    unit: str
    lo_text: str
    hi_text: str
    mux_ids: tuple[int, ...] | None

    def extract(self, word: int) -> int:
        raw = (word >> self.shift) & ((1 << self.length) - 1)
        if self.signed and raw >> (self.length - 1):
            raw -= 1 << self.length
        return raw

    def physical(self, raw: int) -> SignalValue:
        if self.choices is not None:
            return self.choices[raw]
        return raw if self.identity else raw * self.scale + self.offset


def _field(message: Message, signal: Signal) -> Field:
    if signal.byte_order != "little_endian" or signal.is_float:
        raise ConfigError(
            f"{message.name}.{signal.name}: the codec supports little-endian integer signals only"
        )
    conv = signal.conversion
    base = getattr(conv, "_conversion", conv)  # a choice signal wraps its numeric conversion
    type_lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
    type_hi = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    raw_lo = (
        type_lo
        if signal.minimum is None
        else max(type_lo, conv.numeric_scaled_to_raw(signal.minimum))
    )
    raw_hi = (
        type_hi
        if signal.maximum is None
        else min(type_hi, conv.numeric_scaled_to_raw(signal.maximum))
    )
    choices = {int(k): str(v) for k, v in signal.choices.items()} if signal.choices else None
    return Field(
        name=signal.name,
        shift=signal.start,
        length=signal.length,
        signed=signal.is_signed,
        raw_lo=int(raw_lo),
        raw_hi=int(raw_hi),
        to_raw=base.numeric_scaled_to_raw,
        conversion=base,
        scale=float(conv.scale),
        offset=float(conv.offset),
        identity=isinstance(base, IdentityConversion),
        choices=choices,
        inverse={v: k for k, v in choices.items()} if choices else None,
        unit=signal.unit or "",
        lo_text=str(signal.minimum),
        hi_text=str(signal.maximum),
        mux_ids=tuple(signal.multiplexer_ids) if signal.multiplexer_ids else None,
    )


class _Source:
    """Python source of one generated function, with its constants in a namespace."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.ns: dict[str, Any] = {"round": round}

    def const(self, name: str, value: Any) -> str:
        self.ns[name] = value
        return name

    def build(self, name: str) -> Callable[..., Any]:
        exec("\n".join(self.lines), self.ns)  # the source is generated from the DBC only
        return self.ns[name]  # type: ignore[no-any-return]


def _raw_expr(src: _Source, i: int, f: Field, var: str) -> str:
    if isinstance(f.conversion, LinearConversion) and not f.conversion.is_float:
        return f"round(({var} - {src.const(f'O{i}', f.offset)}) / {src.const(f'S{i}', f.scale)})"
    if f.identity:
        return f"round({var})"
    return f"{src.const(f'R{i}', f.to_raw)}({var})"


def _packer(fields: list[Field], counter_shift: int | None) -> Packer:
    """``values, counter -> word`` for one fixed set of fields, or ``None`` when in doubt."""
    src = _Source()
    body = src.lines
    body.append("def pack(values, counter):")
    body.append(f"    if len(values) != {len(fields)}: return None")
    terms = []
    for i, f in enumerate(fields):
        body.append(f"    v = values[{f.name!r}]")
        if f.inverse is not None:
            inv = src.const(f"I{i}", f.inverse)
            body.append(
                f"    r{i} = {inv}[v] if v.__class__ is str else {_raw_expr(src, i, f, 'v')}"
            )
            body.append(f"    if r{i} not in {src.const(f'C{i}', f.choices)}: return None")
        else:
            body.append(f"    r{i} = {_raw_expr(src, i, f, 'v')}")
            body.append(f"    if not {f.raw_lo} <= r{i} <= {f.raw_hi}: return None")
        mask = (1 << f.length) - 1
        terms.append(f"(r{i} & {mask:#x}) << {f.shift}" if f.signed else f"r{i} << {f.shift}")
    if counter_shift is not None:
        terms.append(f"(counter & 15) << {counter_shift}")
    body.append(f"    return {' | '.join(terms) or '0'}")
    return src.build("pack")


def _unpacker(fields: list[Field]) -> Unpacker:
    """``word -> physical values`` of one fixed set of fields, or ``None`` if one is invalid."""
    src = _Source()
    body = src.lines
    body.append("def unpack(w):")
    out = []
    for i, f in enumerate(fields):
        mask = (1 << f.length) - 1
        expr = f"w >> {f.shift} & {mask:#x}" if f.shift else f"w & {mask:#x}"
        if f.signed:
            sign = 1 << (f.length - 1)
            expr = f"(({expr}) ^ {sign:#x}) - {sign:#x}"
        body.append(f"    r{i} = {expr}")
        if f.choices is not None:
            body.append(f"    c{i} = {src.const(f'C{i}', f.choices)}.get(r{i})")
            body.append(f"    if c{i} is None: return None")
            out.append(f"{f.name!r}: c{i}")
            continue
        type_lo = -(1 << (f.length - 1)) if f.signed else 0
        type_hi = (1 << (f.length - 1)) - 1 if f.signed else mask
        if (f.raw_lo, f.raw_hi) != (type_lo, type_hi):
            body.append(f"    if not {f.raw_lo} <= r{i} <= {f.raw_hi}: return None")
        if f.identity:
            out.append(f"{f.name!r}: r{i}")
        else:
            scale, offset = src.const(f"S{i}", f.scale), src.const(f"O{i}", f.offset)
            out.append(f"{f.name!r}: r{i} * {scale} + {offset}")
    body.append(f"    return {{{', '.join(out)}}}")
    return src.build("unpack")


class MessageLayout:
    """The compiled form of one DBC message: fast pack/unpack and the explaining generic path.

    :param reserved: signals the caller never passes (the E2E CRC and counter): packed as 0, except
        the one named ``counter_signal``, which takes the ``counter`` argument of :meth:`pack`.
    """

    def __init__(
        self, message: Message, *, reserved: tuple[str, ...] = (), counter_signal: str | None = None
    ) -> None:
        if message.length > 8 or message.is_container:
            raise ConfigError(f"{message.name}: the codec supports classic CAN frames only")
        self.name = message.name
        self.length = message.length
        self.fields = [_field(message, s) for s in message.signals]
        self.by_name = {f.name: f for f in self.fields}
        self.reserved = reserved
        muxes = [f for s, f in zip(message.signals, self.fields, strict=True) if s.is_multiplexer]
        if len(muxes) > 1:
            raise ConfigError(f"{message.name}: the codec supports one multiplexer per message")
        self.mux = muxes[0] if muxes else None
        self.counter = self.by_name[counter_signal] if counter_signal else None
        self.groups: dict[int | None, list[Field]] = {}
        plain = [f for f in self.fields if f.mux_ids is None]
        if self.mux is None:
            self.groups[None] = plain
        else:
            for value in sorted({i for f in self.fields for i in f.mux_ids or ()}):
                self.groups[value] = plain + [f for f in self.fields if value in (f.mux_ids or ())]
        counter_shift = self.counter.shift if self.counter else None
        self._packers = {
            k: _packer([f for f in g if f.name not in reserved], counter_shift)
            for k, g in self.groups.items()
        }
        self._unpackers = {k: _unpacker(g) for k, g in self.groups.items()}
        self._pack_plain = self._packers.get(None)
        self._unpack_plain = self._unpackers.get(None)
        #: :meth:`unpack`, as the generated function itself when the message has no multiplexer
        self.unpack_word: Unpacker = (
            self._unpack_plain if self._unpack_plain is not None else self.unpack
        )

    # -- the fast path -------------------------------------------------------------------------

    def pack(self, values: Mapping[str, SignalValue], counter: int = 0) -> int:
        """The frame as a little-endian integer for physical ``values``.

        :raises EncodeError: one sentence naming the refused value and its valid range.
        """
        try:
            if self._pack_plain is not None:
                word = self._pack_plain(values, counter)
            else:
                assert self.mux is not None
                m = values[self.mux.name]
                key = self.mux.inverse[m] if isinstance(m, str) and self.mux.inverse else m
                word = self._packers[key](values, counter)  # type: ignore[index]
        except _EXPECTED:
            word = None
        return self.pack_checked(values, counter) if word is None else word

    def unpack(self, word: int) -> dict[str, SignalValue] | None:
        """Physical values of frame ``word``, or ``None`` if one is invalid (:meth:`explain`)."""
        if self._unpack_plain is not None:
            return self._unpack_plain(word)
        assert self.mux is not None
        fn = self._unpackers.get((word >> self.mux.shift) & ((1 << self.mux.length) - 1))
        return None if fn is None else fn(word)

    # -- the generic path ------------------------------------------------------------------------

    def pack_checked(self, values: Mapping[str, SignalValue], counter: int = 0) -> int:
        """The frame's word, every value checked one by one; raises :class:`EncodeError`."""
        for reserved in self.reserved:
            if reserved in values:
                raise EncodeError(f"{self.name}.{reserved} is set by the codec, do not pass it")
        unknown = sorted(set(values) - set(self.by_name))
        if unknown:
            raise EncodeError(
                f"{self.name} has no signal {unknown[0]!r}; its signals are {sorted(self.by_name)}"
            )
        key = None
        if self.mux is not None and self.mux.name in values:
            key = self._raw(self.mux, values[self.mux.name])
            if key not in self.groups:
                ids = sorted(k for k in self.groups if k is not None)
                valid: object = sorted(self.mux.inverse) if self.mux.inverse else ids
                raise EncodeError(
                    f"{self.name}.{self.mux.name} = {values[self.mux.name]!r} is not one of {valid}"
                )
        word = 0
        for f in self.groups.get(key) or [f for f in self.fields if f.mux_ids is None]:
            if f is self.counter:
                raw = counter % (1 << f.length)
            elif f.name in self.reserved:
                raw = 0
            elif f.name not in values:
                raise EncodeError(f"{self.name}.{f.name} is required for encoding")
            else:
                raw = self._raw(f, values[f.name])
            word |= (raw & ((1 << f.length) - 1)) << f.shift
        return word

    def _raw(self, f: Field, value: SignalValue) -> int:
        where = f"{self.name}.{f.name}"
        if isinstance(value, str):
            if f.inverse is None or value not in f.inverse:
                choices = sorted(f.inverse) if f.inverse else None
                raise EncodeError(
                    f"{where} = {value!r} is not one of {choices}"
                    if choices
                    else f"{where} = {value!r} is not a number"
                )
            return f.inverse[value]
        if not isinstance(value, int | float):
            raise EncodeError(f"{where} = {value!r} is not a number")
        if not math.isfinite(value):
            raise EncodeError(f"{where} = {value!r} is not finite")
        raw = int(f.to_raw(value))
        if f.choices is not None:
            if raw not in f.choices:
                raise EncodeError(f"{where} = {value!r} is not one of {sorted(f.choices)}")
        elif not f.raw_lo <= raw <= f.raw_hi:
            unit = f" {f.unit}" if f.unit else ""
            raise EncodeError(
                f"{where} = {float(value)!r}{unit} is outside its range "
                f"[{f.lo_text}, {f.hi_text}]{unit}"
            )
        return raw

    def explain(self, data: bytes | bytearray, frame_id: int) -> DecodeError:
        """Why :meth:`unpack` refused ``data``: one sentence naming the value and valid range."""
        word = int.from_bytes(data, "little")
        key = None
        if self.mux is not None:
            key = self.mux.extract(word)
            if key not in self.groups:
                return DecodeError(
                    f"cannot decode {self.name} (0x{frame_id:03X}): multiplexer {self.mux.name} "
                    f"= {key}, expected {sorted(k for k in self.groups if k is not None)}"
                )
        for f in self.groups[key]:
            raw = f.extract(word)
            if f.choices is not None:
                if raw not in f.choices:
                    return DecodeError(
                        f"{self.name}.{f.name} = {raw} is not one of {sorted(f.choices.values())}"
                    )
            elif not f.raw_lo <= raw <= f.raw_hi:
                unit = f" {f.unit}" if f.unit else ""
                return DecodeError(
                    f"{self.name}.{f.name} = {f.physical(raw)!r}{unit} is outside "
                    f"its range [{f.lo_text}, {f.hi_text}]{unit}"
                )
        return DecodeError(f"cannot decode {self.name} (0x{frame_id:03X})")
