"""Finding a shipped parameter file by name, or any file by path (one rule for every package).

Rig parameter sets, controller configs and scenarios are all "a name of a shipped TOML, or a path".
"""

from __future__ import annotations

from pathlib import Path

from protocol.errors import ConfigError


def shipped_or_path(name_or_path: str | Path, directory: Path, what: str,
                    option: str = "") -> Path:
    """``directory/<name>.toml`` when ``name_or_path`` is a bare name of one, else the path.

    :raises ConfigError: neither exists; the message lists the shipped names.
    """
    text = str(name_or_path)
    shipped = directory / f"{text}.toml"
    path = shipped if "/" not in text and shipped.is_file() else Path(text)
    if not path.is_file():
        names = ", ".join(sorted(p.stem for p in directory.glob("*.toml")))
        where = f"{option} " if option else f"{what}: "
        raise ConfigError(
            f"{where}{text!r} is neither a shipped {what} ({names}) nor a TOML file")
    return path


def read_text(path: Path, what: str) -> str:
    """The file's text; :class:`ConfigError` naming it if it cannot be read."""
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{what}: cannot read {path}: {err}") from err
