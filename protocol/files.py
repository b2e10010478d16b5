"""Finding a shipped parameter file by name, or any file by path (one rule for every package).

Rig parameter sets, controller configs and scenarios are all "a name of a shipped TOML, or a path".
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError


def shipped_or_path(name_or_path: str | Path, directory: Path, what: str, option: str = "") -> Path:
    """``directory/<name>.toml`` when ``name_or_path`` is a bare name of one, else the path.

    :raises ConfigError: neither exists; the message lists the shipped names.
    """
    text = str(name_or_path)
    shipped = directory / f"{text}.toml"
    path = shipped if "/" not in text and shipped.is_file() else Path(text)
    if not path.is_file():
        names = ", ".join(sorted(p.stem for p in directory.glob("*.toml")))
        where = f"{option} " if option else f"{what}: "
        raise ConfigError(f"{where}{text!r} is neither a shipped {what} ({names}) nor a TOML file")
    return path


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
