"""The run folder: its name, the refusal to mix two runs, the bus channel of the run, summary.json.

``summary.json`` is written at the start of a run with room reserved on disk (trailing blanks are
valid JSON), and later rewritten in place, so that the outcome still reaches the disk when the
disk has filled up during the run.
"""

from __future__ import annotations

import contextlib
import json
import os
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any

from protocol import bus as bus_mod
from protocol.errors import ConfigError

RECORDINGS = Path("recordings")
SUMMARY = "summary.json"
RESERVED_BYTES = 256 * 1024
#: files a run writes; one of them in a folder means a run already lives there
RUN_FILES = ("summary.json", "can.log", "run.rrd", "scenario.toml", "series.npz")


def resolve_bus(spec: str, run_id: str) -> str:
    """The bus of the run: ``virtual`` and ``zenoh`` without a channel get one unique to it."""
    parsed = bus_mod.parse_bus_spec(spec)  # fills in the default channel when none is named
    named = ":" in spec.partition("?")[0]
    if parsed.interface in ("virtual", "zenoh") and not named:
        return str(bus_mod.BusSpec(parsed.interface, f"run_{run_id}", parsed.options))
    return str(parsed)


def new_run_id() -> str:
    return uuid.uuid4().hex[:10]


def output_folder(path: Path | str, option: str = "--out") -> Path:
    """Create a command's output folder ``path`` (and its parents); returns it.

    :raises ConfigError: ``path`` is a file, or cannot be created (with the system's reason),
        named as the command-line ``option`` that gave it.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{option} {folder}: is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(
            f"{option} {folder}: cannot create the folder: {err.strerror or err}"
        ) from err
    return folder


def run_folder(
    scenario: str, controller: str, out: Path | None, *, overwrite: bool, root: Path | None = None
) -> Path:
    """Create the run folder: ``out``, or a new one under ``recordings/``.

    :raises ConfigError: ``out`` is a file, or holds another run and ``overwrite`` is false.
    """
    if out is not None:
        folder = Path(out)
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"--out {folder}: is a file, not a folder")
        held = [name for name in RUN_FILES if (folder / name).exists()]
        if held and not overwrite:
            raise ConfigError(
                f"--out {folder}: holds another run ({', '.join(held)}); pass "
                "--overwrite to replace it, or choose another folder"
            )
        if held:
            for path in folder.iterdir():
                if path.is_file():
                    path.unlink()
    else:
        base = root if root is not None else Path.cwd() / RECORDINGS
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        law = controller.replace(":", "_").replace("/", "_")
        folder = base / f"{stamp}_{scenario}_{law}"
        n = 1
        while folder.exists():
            n += 1
            folder = base / f"{stamp}_{scenario}_{law}_{n}"
    return output_folder(folder)


class SummaryFile:
    """``summary.json`` of a run, rewritten in place over space reserved at the start."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / SUMMARY

    def reserve(self, data: dict[str, Any]) -> None:
        text = _dumps(data)
        with open(self.path, "w", encoding="utf-8") as f:
            f.write(text + " " * max(0, RESERVED_BYTES - len(text)))

    def write(self, data: dict[str, Any]) -> None:
        """Write ``data``; in place (no new disk blocks) when it fits the reserved room."""
        text = _dumps(data)
        try:
            size = self.path.stat().st_size
        except OSError:
            size = 0
        if len(text.encode()) <= size:
            with open(self.path, "r+b") as f:
                f.write(text.encode())
                f.write(b" " * (size - len(text.encode())))
                with contextlib.suppress(OSError):
                    f.flush()
                    os.fsync(f.fileno())
            return
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(text)
        os.replace(tmp, self.path)


def _dumps(data: dict[str, Any]) -> str:
    return json.dumps(data, indent=2, default=str) + "\n"


def trim_partial_line(path: Path) -> None:
    """Cut a text log back to its last whole line (a full disk may leave half of one)."""
    try:
        with open(path, "rb+") as f:
            size = f.seek(0, os.SEEK_END)
            if size == 0:
                return
            f.seek(max(0, size - 4096))
            tail = f.read()
            if tail.endswith(b"\n"):
                return
            cut = tail.rfind(b"\n")
            f.truncate(size - len(tail) + cut + 1 if cut >= 0 else max(0, size - len(tail)))
    except OSError:
        pass
