"""Fault tables: ``[faults]`` of a scenario or a ``--faults`` file.

``[faults.bus]`` is applied by the bus factory of each node to the frames that node sends
(``protocol/faults.py``); ``[faults.rig]`` by the rig emulator to its plant and sensors
(``rig_emulator/faults.py``). This module only reads and checks the file's top level; each side
validates its own table and names the bad key.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError

SECTIONS = ("bus", "rig", "seed")


def load_faults_file(path: Path) -> dict[str, Any]:
    """The ``[faults]`` table of ``path`` (or the whole file if it has no such table)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: cannot read faults: {err}") from err
    faults = data.get("faults", data)
    check_faults(faults, str(path))
    return faults


def check_faults(faults: dict[str, Any], origin: str = "faults") -> None:
    for key in faults:
        if key not in SECTIONS:
            raise ConfigError(f"{origin}: faults.{key}: unknown section; valid: {list(SECTIONS)}")
