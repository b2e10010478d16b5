"""TOML files, one rule for every package: finding, reading, saying where a key is, writing.

Rig parameter sets, controller configs and scenarios are all "a name of a shipped TOML, or a path"
(:func:`shipped_or_path`, :func:`shipped_names`). Every loader reads through :func:`read_text` and
:func:`parse_toml`, so an unreadable, non-UTF-8, malformed or absurdly nested file is one
:class:`ConfigError` line everywhere. :func:`where` gives the ``file:line`` of a key for those
messages; :func:`toml_document` and :func:`toml_value` write TOML back (the run folder's files).
"""

from __future__ import annotations

import datetime
import json
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError
from protocol.tables import short

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


# -- finding ----------------------------------------------------------------------------------


def shipped_names(directory: Path) -> list[str]:
    """The names of the TOML files shipped in ``directory`` (``lab`` for ``lab.toml``), sorted."""
    return sorted(p.stem for p in directory.glob("*.toml"))


def shipped_or_path(
    name_or_path: str | Path,
    directory: Path,
    what: str,
    option: str = "",
    base: Path | None = None,
) -> Path:
    """``directory/<name>.toml`` when ``name_or_path`` is a bare name of one, else the path.

    A relative path is looked up in ``base`` first (the folder of the file that names it), then
    as given.

    :raises ConfigError: neither exists; the message lists the shipped names.
    """
    text = str(name_or_path)
    shipped = directory / f"{text}.toml"
    if "/" not in text and shipped.is_file():
        return shipped
    path = Path(text)
    if base is not None and text and (base / path).is_file():
        return (base / path).resolve()
    if not path.is_file():
        names = ", ".join(shipped_names(directory))
        where_ = f"{option} " if option else f"{what}: "
        raise ConfigError(f"{where_}{text!r} is neither a shipped {what} ({names}) nor a TOML file")
    return path


# -- reading ----------------------------------------------------------------------------------


def read_text(path: Path, what: str) -> str:
    """The file's text; :class:`ConfigError` naming it if it cannot be read."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"{what}: cannot read {path}: not UTF-8 text (byte {err.start}: "
            f"{err.object[err.start : err.start + 1]!r}); save it as UTF-8"
        ) from None
    except OSError as err:
        raise ConfigError(f"{what}: cannot read {path}: {err.strerror or err}") from None


def parse_toml(text: str, origin: str) -> dict[str, Any]:
    """``text`` parsed as TOML; :class:`ConfigError` (one line) on bad syntax or absurd nesting."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{origin}: not valid TOML: {err}") from err
    except RecursionError:
        raise ConfigError(f"{origin}: not valid TOML: nested too deep") from None


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """The TOML file at ``path`` (UTF-8); :class:`ConfigError` naming it if it cannot be used."""
    return parse_toml(read_text(Path(path), what), f"{what} {path}")


# -- where a key is ---------------------------------------------------------------------------


def _header(stripped: str) -> str:
    """The table name of a ``[a.b]`` or ``[[a.b]]`` line (a comment after it dropped)."""
    return stripped.split("#", 1)[0].strip().strip("[]").strip()


def key_line(text: str, key: str, table: str | None = None, index: int | None = None) -> int | None:
    """The number (from 1) of the line of ``text`` where ``key`` is assigned, or ``None``.

    ``key`` is a dotted key; a line assigning it whole or by its last part (``mass_kg``,
    ``rig.mass_kg``, ``"rig.mass_kg"``) counts. ``table``: ``None`` anywhere in the file, ``""``
    only at the top level (before any table), else only in the table ``[table]``, or in the
    ``index``-th ``[[table]]`` of an array of tables. When no line assigns ``key``, the line of the
    first table named ``key``.
    """
    lines = text.splitlines()
    leaf = key.rsplit(".", 1)[-1]
    seen = -1
    inside = table is None or table == ""
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if stripped.startswith("["):
            name = _header(stripped)
            if table and name == table:
                seen += 1
                inside = index is None or seen == index
            else:
                inside = table is None
            continue
        if inside and "=" in stripped:
            lhs = stripped.split("=", 1)[0].strip().strip("\"'")
            if lhs == leaf or lhs.endswith("." + leaf):
                return number
    for number, line in enumerate(lines, start=1):  # the key may name a table
        if line.strip().startswith("[") and _header(line.strip()) == key:
            return number
    return None


def where(
    text: str, origin: str, key: str, table: str | None = None, index: int | None = None
) -> str:
    """``origin:N``, the line of ``key`` (:func:`key_line`), or ``origin`` when it is not found."""
    number = key_line(text, key, table, index)
    return origin if number is None else f"{origin}:{number}"


# -- writing ----------------------------------------------------------------------------------


def toml_string(text: str) -> str:
    """A TOML basic string (JSON's escapes are TOML's; DEL is escaped too)."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_key(key: str) -> str:
    """``key`` bare when TOML allows it, else quoted."""
    return key if _BARE_KEY.fullmatch(key) else toml_string(key)


def toml_value(value: Any) -> str:
    """One TOML value: bool, int, float (``inf``/``nan`` too), string, date or time, array,
    inline table.

    :raises ConfigError: a value TOML cannot hold (``None``, an object).
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # Python's inf/nan are TOML's
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, datetime.date | datetime.time):
        return value.isoformat()
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise ConfigError(f"{short(value)} cannot be written as TOML")


def _array_of_tables(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, Mapping) for v in value)


def toml_lines(table: Mapping[str, Any], prefix: str = "") -> list[str]:
    """``table`` as TOML lines: ``[prefix]`` and its plain values, then each sub-table as
    ``[prefix.key]`` and each array of tables as ``[[prefix.key]]`` (the values of its tables
    inline), a blank line before every table header."""
    lines = [f"[{prefix}]"] if prefix else []
    lines += [
        f"{toml_key(k)} = {toml_value(v)}"
        for k, v in table.items()
        if not isinstance(v, Mapping) and not _array_of_tables(v)
    ]
    for key, value in table.items():
        name = f"{prefix}.{toml_key(key)}" if prefix else toml_key(key)
        if isinstance(value, Mapping):
            lines += ["", *toml_lines(value, name)]
        elif _array_of_tables(value):
            for item in value:
                lines += ["", f"[[{name}]]"]
                lines += [f"{toml_key(k)} = {toml_value(v)}" for k, v in item.items()]
    return lines


def toml_document(doc: Mapping[str, Any], comment: str = "") -> str:
    """``doc`` as the text of a TOML file, ``comment`` (its lines) on top as ``#`` lines."""
    lines = [f"# {line}" for line in comment.splitlines()]
    body = toml_lines(doc)
    while body and body[0] == "":
        body.pop(0)
    if lines and body:
        lines.append("")
    return "\n".join([*lines, *body]) + "\n"
