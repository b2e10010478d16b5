"""Checks of the values of a parsed TOML document that name the key and the line it stands on.

:class:`Source` keeps the raw text so that an error says ``origin:line: key: what is wrong``;
the checkers raise :class:`~protocol.errors.ScenarioError` (a :class:`ConfigError`: exit 2).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

from protocol.errors import ScenarioError
from protocol.files import where
from protocol.tables import short


class Source:
    """The raw text, to say on which line a key stands."""

    def __init__(self, text: str, origin: str) -> None:
        self.text = text
        self.origin = origin

    def where(self, key: str, table: str | None = None) -> str:
        """``origin:line`` of ``key``; an index (``trajectory.speed[1].at_s``) picks which
        ``[[table]]`` of an array."""
        index = re.search(r"\[(\d+)\]", key)
        plain = re.sub(r"\[\d+\]", "", key)
        return where(self.text, self.origin, plain, table, int(index.group(1)) if index else None)

    def error(self, key: str, message: str, table: str | None = None) -> ScenarioError:
        return ScenarioError(f"{self.where(key, table)}: {key}: {message}")


def number(
    src: Source,
    table: dict[str, Any],
    key: str,
    path: str,
    *,
    tbl: str | None,
    lo: float | None = None,
    hi: float | None = None,
    required: bool = True,
    default: float | None = None,
    lo_open: bool = False,
) -> float | None:
    if key not in table:
        if required:
            raise ScenarioError(f"{src.origin}: {path}: missing (required)")
        return default
    value = table[key]
    if lo_open:  # (lo, hi]
        bound = f"> {lo}" if hi is None else f"in ({lo}, {hi}]"
    else:
        bound = f"in [{'' if lo is None else lo}, {'' if hi is None else hi}]"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise src.error(path, f"{short(value)} is not a number; valid: {bound}", tbl)
    try:
        value = float(value)
    except OverflowError:  # a TOML integer beyond any float
        raise src.error(path, f"{short(value)} is out of range; valid: {bound}", tbl) from None
    if (
        not math.isfinite(value)
        or (lo is not None and (value <= lo if lo_open else value < lo))
        or (hi is not None and value > hi)
    ):
        raise src.error(path, f"{value!r} is out of range; valid: {bound}", tbl)
    return value


def as_table(src: Source, value: Any, path: str, what: str, tbl: str | None) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise src.error(path, f"{short(value)} is not a table; {what}", tbl)
    return value


def check_keys(src: Source, table: Any, allowed: set[str], path: str, tbl: str | None) -> None:
    if not isinstance(table, dict):  # the key stands in the table above it
        key = re.sub(r"\[\d+\]$", "", path)
        parent = key.rsplit(".", 1)[0] if "." in key else None
        raise src.error(
            path or "(top)",
            f"{short(table)} is not a table; valid keys: {sorted(allowed)}",
            parent,
        )
    for key in table:
        if key not in allowed:
            full = f"{path}.{key}" if path else key
            raise src.error(full, f"unknown key; valid keys: {sorted(allowed)}", tbl)


def too_deep(value: Any, limit: int, level: int = 0) -> bool:
    """True when ``value`` nests tables/arrays deeper than ``limit`` (iterative: no recursion)."""
    stack = [(value, level)]
    while stack:
        item, depth = stack.pop()
        if depth > limit:
            return True
        if isinstance(item, dict):
            stack += [(v, depth + 1) for v in item.values()]
        elif isinstance(item, list):
            stack += [(v, depth + 1) for v in item]
    return False


def nonempty_string(
    src: Source,
    data: Mapping[str, Any],
    key: str,
    path: str,
    tbl: str | None,
    what: str,
    required: bool = True,
) -> str | None:
    value = data.get(key)
    if value is None and not required:
        return None
    if not isinstance(value, str) or not value or len(value) > 4096:
        raise src.error(path, f"{short(value)} {what}", tbl)
    return value
