"""Typed tables: a frozen dataclass built from a TOML table, every value checked by its type.

``build(cls, table, where)`` accepts only the dataclass's fields, checks each value against the
field's annotation (``float``: a finite number, never a bool; ``int``: an integer, never a bool;
``str``; ``X | None``) and turns every ``TypeError``/``ValueError``/``OverflowError`` of the
constructor into one :class:`ConfigError` line naming ``where.key`` and the value.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

from protocol.errors import ConfigError

T = TypeVar("T")
#: Largest integer accepted in a table (frame counts, seeds): 64 bits.
INT_MAX = 2**64 - 1


def short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (a huge value names itself, not a page)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**30:
        return f"an integer of {len(str(abs(value)))} digits"
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _kinds(annotation: Any) -> tuple[type, ...]:
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        return tuple(k for a in typing.get_args(annotation) for k in _kinds(a))
    if annotation is None or annotation is type(None):
        return (type(None),)
    return (origin or annotation,)


def check_value(value: Any, kinds: tuple[type, ...], key: str) -> Any:
    """``value`` if it fits one of ``kinds`` (float: finite number; int: integer)."""
    if value is None and type(None) in kinds:
        return None
    if isinstance(value, bool):
        if bool in kinds:
            return value
    elif isinstance(value, int) and int in kinds:
        if abs(value) > INT_MAX:
            raise ConfigError(f"{key}: {short(value)} is out of range; valid: |n| <= 2**64 - 1")
        return value
    elif isinstance(value, int | float) and float in kinds:
        x = float(value) if abs(value) < 1e308 else math.inf
        if not math.isfinite(x):
            raise ConfigError(f"{key}: {short(value)} is not a finite number")
        return x
    elif isinstance(value, str) and str in kinds:
        return value
    words = {float: "number", int: "integer", str: "string", bool: "true or false"}
    names = " or ".join(words.get(k, k.__name__) for k in kinds if k is not type(None))
    article = "an" if names[:1] in "aeiou" else "a"
    raise ConfigError(f"{key}: {short(value)} is not {article} {names}")


def build(cls: type[T], table: Any, where: str) -> T:
    """An instance of dataclass ``cls`` from ``table``; :class:`ConfigError` names the key."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: {short(table)} is not a table")
    hints = typing.get_type_hints(cls)
    valid = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    values = {}
    for key, value in table.items():
        if key not in valid:
            raise ConfigError(f"{where}.{key}: unknown key; valid keys: {sorted(valid)}")
        values[key] = check_value(value, _kinds(hints[key]), f"{where}.{key}")
    try:
        return cls(**values)
    except ConfigError as err:
        text = str(err)
        raise ConfigError(text if text.startswith(where) else f"{where}: {text}") from None
    except (TypeError, ValueError, OverflowError) as err:
        raise ConfigError(f"{where}: {err}") from None


def array_of_tables(value: Any, where: str) -> list[dict[str, Any]]:
    """``value`` as a list of tables (``[[where]]``); one table alone is a list of one."""
    items = value if isinstance(value, list) else [value]
    for item in items:
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: {short(item)} is not a table; give [[{where}]] tables")
    return items
