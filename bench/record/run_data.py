"""One run folder, read: its ``summary.json``, its resolved scenario and its per-step series
(:func:`bench.record.export.load_series`: the CAN log decoded with the project's codec)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.record.export import load_series, run_scenario_of
from bench.record.summary import check_summary, read_summary
from bench.scenario.load import Scenario
from protocol.errors import ConfigError


@dataclass(frozen=True)
class Run:
    """One run folder, read: its summary, scenario and per-step series."""

    folder: Path
    summary: dict[str, Any]
    scenario: Scenario
    series: dict[str, np.ndarray]

    @property
    def label(self) -> str:
        return f"{self.summary.get('controller', '?')} / {self.scenario.name}"

    @property
    def outcome(self) -> str:
        return str(self.summary.get("outcome", self.summary.get("verdict", "?")))

    @property
    def reasons(self) -> list[str]:
        return [str(r) for r in self.summary.get("reasons", self.summary.get("failures", []))]

    @property
    def metrics(self) -> dict[str, Any]:
        m = self.summary.get("metrics", {})
        return dict(m) if isinstance(m, dict) else {}


def read_run(folder: Path | str) -> Run:
    """A run folder's summary, scenario and series.

    :raises ConfigError: not a run folder (no ``summary.json``, ``scenario.toml`` or ``can.log``).
    """
    folder = Path(folder)
    path = folder / "summary.json"
    if not path.is_file():
        raise ConfigError(f"{folder}: not a run folder (no summary.json)")
    summary = check_summary(read_summary(path), path)
    return Run(folder, summary, run_scenario_of(folder), load_series(folder))
