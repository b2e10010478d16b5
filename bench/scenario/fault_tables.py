"""Fault tables: ``[faults]`` of a scenario or a ``--faults`` file.

``[faults.bus]`` is applied by the bus factory of each node to the frames that node sends
(``protocol/bus_faults.py``); ``[faults.rig]`` by the rig emulator to its plant and sensors
(``rig_emulator/plant_faults.py``). This module reads the file, checks its top level and the bus
table here; the rig table is checked by the rig emulator's own ``--check`` before the run starts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from protocol.bus_faults import parse_bus_faults
from protocol.errors import ConfigError
from protocol.files import read_toml
from protocol.tables import check_value, short

SECTIONS = ("bus", "rig", "seed")


def load_faults_file(path: Path) -> dict[str, Any]:
    """The ``[faults]`` table of ``path`` (or the whole file if it has no such table)."""
    data = read_toml(path, "--faults")
    faults = data.get("faults", data)
    check_faults(faults, str(path))
    assert isinstance(faults, dict)
    return faults


def check_faults(faults: Any, origin: str = "faults") -> None:
    """The top level of a ``[faults]`` table, and its bus table; one line naming the key."""
    if not isinstance(faults, dict):
        raise ConfigError(f"{origin}: faults: {short(faults)} is not a table")
    for key, value in faults.items():
        if key not in SECTIONS:
            raise ConfigError(f"{origin}: faults.{key}: unknown section; valid: {list(SECTIONS)}")
        if key != "seed" and not isinstance(value, dict):
            raise ConfigError(f"{origin}: faults.{key}: {short(value)} is not a table")
    try:
        if "seed" in faults:
            check_value(faults["seed"], (int,), "faults.seed")
        if "bus" in faults:
            parse_bus_faults(faults["bus"])
    except ConfigError as err:
        raise ConfigError(f"{origin}: {err}") from None
