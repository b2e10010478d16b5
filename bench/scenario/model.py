"""The scenario as the bench uses it: frozen dataclasses, the set-points and soil load over time,
and the way back to TOML (``scenario.toml`` in the run folder).

Validation of a scenario file lives in :mod:`bench.scenario.parse`; finding one by name or path
in :mod:`bench.scenario.load`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from bench.scenario.settling import SETTLE_DWELL_S
from protocol.files import toml_document, toml_lines


@dataclass(frozen=True)
class SpeedChange:
    """Desired advance speed ``mm_per_s`` from ``at_s`` on."""

    at_s: float
    mm_per_s: float


@dataclass(frozen=True)
class LoadChange:
    """Soil load ``force_kN`` from time ``at_s`` or from the moment the rig reaches ``from_mm``.

    ``ramp_s`` > 0 ramps linearly from the previous load over that time instead of stepping.
    """

    force_kN: float
    at_s: float | None = None
    from_mm: float | None = None
    ramp_s: float = 0.0


@dataclass(frozen=True)
class Expect:
    """Verdict thresholds; ``None`` means not judged. ``settle_dwell_s`` is part of what settled
    means (:func:`bench.scenario.settling.settle_index`), for every run, judged or not."""

    settle_time_s_max: float | None = None
    final_error_mm_max: float | None = None
    max_error_after_settle_mm_max: float | None = None
    rms_error_mm_max: float | None = None
    saturated_fraction_max: float | None = None
    safe_stop: bool = False
    command_latency_ms_p99_max: float | None = None  # realtime only
    sync_jitter_ms_max: float | None = None  # realtime only: beyond it the bench overran (error)
    settle_dwell_s: float = SETTLE_DWELL_S


@dataclass(frozen=True)
class Scenario:
    """One validated scenario."""

    name: str
    description: str
    rig: str
    duration_s: float
    period_s: float
    start_position_mm: float
    trajectory_start_mm: float
    speeds: tuple[SpeedChange, ...]
    loads: tuple[LoadChange, ...]
    expect: Expect = field(default_factory=Expect)
    faults: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    controller_datasheet: str | None = None
    rig_perturb: dict[str, float] = field(default_factory=dict)
    #: ``[realtime]``: run under the realtime profile (as ``--rt``), on these cores (``cpus``)
    rt: bool = False
    rt_cpus: tuple[int, ...] = ()

    @property
    def steps(self) -> int:
        """Number of periods of the run (``BenchSync`` goes out for 0..steps)."""
        return round(self.duration_s / self.period_s)

    def speed_at(self, t_s: float) -> float:
        """The operator's desired speed (mm/s) at ``t_s``, unsmoothed."""
        speed = self.speeds[0].mm_per_s
        for change in self.speeds:
            if change.at_s <= t_s + 1e-9:
                speed = change.mm_per_s
        return speed

    def reference_mm(self, t_s: float) -> float:
        """The bench's reference r(t_s) (mm) of the operator's set-points: the formula of
        :mod:`bench.scenario.reference` (docs/hil.md), what the bench judges the controller
        against."""
        from bench.scenario.reference import Reference

        return Reference(
            self.trajectory_start_mm, [(s.at_s, s.mm_per_s) for s in self.speeds], self.period_s
        ).mm(t_s)

    def load_kN(self, t_s: float, position_mm: float | None, triggered: dict[int, float]) -> float:
        """The soil load (kN) at ``t_s``: changes by time, or from the moment the rig reached a
        position (``triggered`` keeps when each position trigger fired; the caller keeps it
        between calls); a later ``[[load]]`` overrides an earlier one once active; a ramp goes
        linearly from the load before it."""
        force = 0.0
        for i, change in enumerate(self.loads):
            if change.at_s is not None:
                begin: float | None = change.at_s if t_s + 1e-9 >= change.at_s else None
            else:
                if (
                    i not in triggered
                    and position_mm is not None
                    and change.from_mm is not None
                    and position_mm >= change.from_mm
                ):
                    triggered[i] = t_s
                begin = triggered.get(i)
            if begin is None:
                continue
            before, force = force, change.force_kN
            if change.ramp_s > 0 and t_s < begin + change.ramp_s:
                force = before + (change.force_kN - before) * (t_s - begin) / change.ramp_s
        return force

    def to_toml(self) -> str:
        """The resolved scenario as TOML (written to the run folder as ``scenario.toml``)."""
        doc: dict[str, Any] = {"name": self.name, "description": self.description}
        if self.controller_datasheet:
            doc["controller_datasheet"] = self.controller_datasheet
        rig: dict[str, Any] = {"name": self.rig}
        if self.rig_perturb:
            rig["perturb"] = dict(self.rig_perturb)
        doc |= {
            "duration_s": self.duration_s,
            "period_s": self.period_s,
            "rig": rig,
            "start": {"position_mm": self.start_position_mm},
            "trajectory": {
                "start_mm": self.trajectory_start_mm,
                "speed": [{"at_s": s.at_s, "mm_per_s": s.mm_per_s} for s in self.speeds],
            },
        }
        if self.loads:
            doc["load"] = [_load_table(load) for load in self.loads]
        expect = {f.name: getattr(self.expect, f.name) for f in fields(Expect)}
        doc["expect"] = {key: value for key, value in expect.items() if value is not None}
        if self.faults:
            doc["faults"] = self.faults
        if self.rt or self.rt_cpus:
            doc["realtime"] = {"rt": self.rt, "cpus": list(self.rt_cpus)}
        return toml_document(doc)


def _load_table(load: LoadChange) -> dict[str, Any]:
    table: dict[str, Any] = {}
    if load.at_s is not None:
        table["at_s"] = load.at_s
    if load.from_mm is not None:
        table["from_mm"] = load.from_mm
    table["force_kN"] = load.force_kN
    if load.ramp_s:
        table["ramp_s"] = load.ramp_s
    return table


def faults_to_toml(faults: dict[str, Any], prefix: str = "faults") -> list[str]:
    """A ``[faults]`` table (as parsed) back to TOML lines; the nodes' loaders judge the values."""
    return toml_lines(faults, prefix)
