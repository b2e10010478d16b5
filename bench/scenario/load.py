"""Scenarios: the public TOML format, validated into frozen dataclasses.

A scenario says which rig runs, for how long, where it starts, the operator's speed set-points,
the soil load on the load cylinders or cutter head, optional faults and the verdict thresholds.
The format is documented in ``docs/scenarios.md``. Every error names the key and, where the key
is in the file, its line.

This module finds a scenario (shipped by name, or a file by path); the dataclasses and their
set-point and load functions are in :mod:`bench.scenario.model`, the validation in
:mod:`bench.scenario.parse`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from bench.scenario.model import Expect, LoadChange, Scenario, SpeedChange, faults_to_toml
from bench.scenario.parse import parse_scenario
from protocol.errors import ConfigError, ScenarioError
from protocol.files import read_text, shipped_names, shipped_or_path

__all__ = [
    "Expect",
    "LoadChange",
    "Scenario",
    "ScenarioError",
    "SpeedChange",
    "builtin_names",
    "faults_to_toml",
    "load_scenario",
    "parse_scenario",
    "with_faults",
]

BUILTIN_DIR = Path(__file__).with_name("builtin")


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the bench."""
    return shipped_names(BUILTIN_DIR)


def load_scenario(name_or_path: str, base: Path | None = None) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path (relative to ``base`` when
    it is there, e.g. the folder of the campaign file that names it).

    :raises ScenarioError: unknown name (lists the built-in ones), unreadable file, bad content.
    """
    try:
        path = shipped_or_path(name_or_path, BUILTIN_DIR, "scenario", base=base)
        text = read_text(path, "scenario")
    except ConfigError as err:
        raise ScenarioError(str(err)) from None
    return parse_scenario(text, str(path))


def with_faults(scenario: Scenario, faults: dict[str, Any]) -> Scenario:
    """``scenario`` with ``faults`` merged over its own ``[faults]`` table."""
    merged = {**scenario.faults, **faults}
    return replace(scenario, faults=merged)
