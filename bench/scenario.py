"""Scenarios: the public TOML format, validated into frozen dataclasses.

A scenario says which rig runs, for how long, where it starts, the operator's speed set-points,
the soil load on the load cylinders or cutter head, optional faults and the verdict thresholds.
The format is documented in ``docs/scenarios.md``. Every error names the key and, where the key
is in the file, its line.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from bench.perturb import parse_factors
from protocol.errors import ConfigError, ScenarioError
from protocol.files import (
    parse_toml,
    read_text,
    shipped_names,
    shipped_or_path,
    toml_document,
    toml_lines,
    where,
)
from protocol.tables import short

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

BUILTIN_DIR = Path(__file__).with_name("scenarios")
DEFAULT_PERIOD_S = 0.08
#: Longest run accepted (a day of simulated time).
DURATION_MAX_S = 86400.0
#: Deepest nesting of tables and arrays accepted in a scenario file.
NESTING_MAX = 8


@dataclass(frozen=True)
class _Ranges:
    """Ranges of the scenario's values that the DBC carries on the bus (never hard-coded)."""

    period_s: tuple[float, float]
    speed_mm_per_s: tuple[float, float]
    force_kN: tuple[float, float]
    position_mm: tuple[float, float]
    steps_max: int


@functools.cache
def dbc_ranges() -> _Ranges:
    """The ranges of BenchSync.Period, OperatorSetpoint.DesiredSpeed, LoadCmd.LoadForce,
    RigFeedback.EncoderPosition / OperatorSetpoint.StartPosition and BenchSync.Step."""
    from protocol import codec

    db = codec.load()

    def rng(message: str, signal: str) -> tuple[float, float]:
        sig = db.message(message).get_signal_by_name(signal)
        assert sig.minimum is not None and sig.maximum is not None  # every signal has a range
        return float(sig.minimum), float(sig.maximum)

    period_ms = rng("BenchSync", "Period")
    encoder, start = rng("RigFeedback", "EncoderPosition"), rng("OperatorSetpoint", "StartPosition")
    return _Ranges(
        period_s=(round(period_ms[0] * 1e-3, 9), round(period_ms[1] * 1e-3, 9)),
        speed_mm_per_s=rng("OperatorSetpoint", "DesiredSpeed"),
        force_kN=rng("LoadCmd", "LoadForce"),
        position_mm=(max(encoder[0], start[0]), min(encoder[1], start[1])),
        steps_max=int(rng("BenchSync", "Step")[1]),
    )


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
    """Verdict thresholds; ``None`` means not judged."""

    settle_time_s_max: float | None = None
    final_error_mm_max: float | None = None
    max_error_after_settle_mm_max: float | None = None
    rms_error_mm_max: float | None = None
    saturated_fraction_max: float | None = None
    safe_stop: bool = False
    command_latency_ms_p99_max: float | None = None  # realtime only
    sync_jitter_ms_max: float | None = None  # realtime only: beyond it the bench overran (error)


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
        :mod:`bench.reference` (docs/hil.md), what the bench judges the controller against."""
        from bench.reference import Reference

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


# -- parsing ----------------------------------------------------------------------------------


class _Source:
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


_TOP_KEYS = {
    "name",
    "description",
    "rig",
    "controller_datasheet",
    "duration_s",
    "period_s",
    "start",
    "trajectory",
    "load",
    "expect",
    "faults",
}


def _number(
    src: _Source,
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
    rng = f"[{'' if lo is None else lo}, {'' if hi is None else hi}]"
    bound = f"> {lo}" if lo_open else f"in {rng}"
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


def _table(src: _Source, value: Any, path: str, what: str, tbl: str | None) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise src.error(path, f"{short(value)} is not a table; {what}", tbl)
    return value


def _check_keys(src: _Source, table: Any, allowed: set[str], path: str, tbl: str | None) -> None:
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


def _depth(value: Any, limit: int, level: int = 0) -> bool:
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


def _string(
    src: _Source,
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


def _rig(src: _Source, data: dict[str, Any]) -> tuple[str, dict[str, float]]:
    """``rig = "lab"``, or a ``[rig]`` table with ``name`` and an optional ``[rig.perturb]``."""
    raw = data.get("rig")
    from bench.node_inputs import rigs_dir

    names = ", ".join(shipped_names(rigs_dir()))
    what = f"must name a rig parameter set ({names}) or a rig TOML path"
    if not isinstance(raw, dict):
        rig = _string(src, data, "rig", "rig", None, what)
        assert rig is not None
        return rig, {}
    _check_keys(src, raw, {"name", "perturb"}, "rig", "rig")
    rig = _string(src, raw, "name", "rig.name", "rig", what)
    assert rig is not None
    perturb = _table(
        src, raw.get("perturb", {}), "rig.perturb", "give 'section.key' = factor", "rig"
    )
    try:
        factors = parse_factors(perturb, "rig.perturb")
    except ConfigError as err:  # "rig.perturb: <key>: ..." -> the key's line
        parts = str(err).split(": ", 2)
        line = src.where(parts[1], "rig.perturb") if len(parts) == 3 else src.origin
        raise ScenarioError(f"{line}: {err}") from None
    return rig, factors


def _check_faults(src: _Source, faults: dict[str, Any]) -> None:
    """The top level and the bus table of ``[faults]``, errors at the key's line (the rig table
    is checked by the rig emulator before the run)."""
    from bench.fault_tables import check_faults

    try:
        check_faults(faults, src.origin)
    except ConfigError as err:
        text = str(err).removeprefix(f"{src.origin}: ")
        found = re.search(r"faults(?:\.[A-Za-z_]\w*)+", text)
        key = found.group(0) if found else "faults"
        line = src.where(key, key.rsplit(".", 1)[0] if "." in key else None)
        if line == src.origin and "." in key:  # the table itself, or an inline value
            line = src.where(
                key.rsplit(".", 1)[0], key.rsplit(".", 2)[0] if key.count(".") > 1 else None
            )
        raise ScenarioError(f"{line}: {text}") from None


def parse_scenario(text: str, origin: str = "<scenario>") -> Scenario:
    """Validate scenario TOML ``text``; ``origin`` names it in error messages.

    :raises ScenarioError: a syntax error, unknown or missing key, or a value out of range; the
        message is one line: ``origin:line: key: what is wrong; valid: ...``.
    """
    src = _Source(text, origin)
    try:
        data = parse_toml(text, origin)
    except ConfigError as err:
        raise ScenarioError(str(err)) from err
    if _depth(data, NESTING_MAX):
        raise ScenarioError(f"{origin}: nested deeper than {NESTING_MAX} tables/arrays")
    ranges = dbc_ranges()
    pos_lo, pos_hi = ranges.position_mm
    _check_keys(src, data, _TOP_KEYS, "", None)
    name = data.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]{1,100}", name):
        raise src.error("name", f"{short(name)} must be a word of 1-100 letters, digits, _ . -")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise src.error("description", f"{short(description)} must be a string")
    from bench.node_inputs import configs_dir

    controller_datasheet = _string(
        src,
        data,
        "controller_datasheet",
        "controller_datasheet",
        None,
        f"must name a controller datasheet ({', '.join(shipped_names(configs_dir()))}) or a "
        "controller config TOML path",
        required=False,
    )
    rig, rig_perturb = _rig(src, data)
    period_s = _number(
        src,
        data,
        "period_s",
        "period_s",
        tbl=None,
        lo=ranges.period_s[0],
        hi=ranges.period_s[1],
        required=False,
        default=DEFAULT_PERIOD_S,
    )
    duration_s = _number(
        src, data, "duration_s", "duration_s", tbl=None, lo=0.0, hi=DURATION_MAX_S, lo_open=True
    )
    assert duration_s is not None and period_s is not None
    if duration_s < period_s:
        raise src.error("duration_s", f"{duration_s} is shorter than one period ({period_s} s)")
    if round(duration_s / period_s) > ranges.steps_max:
        raise src.error(
            "duration_s",
            f"{duration_s} s is more than BenchSync.Step can count "
            f"({ranges.steps_max} periods of {period_s} s)",
        )

    start = data.get("start")
    if start is None:
        raise ScenarioError(f"{origin}: start: missing table [start] with position_mm")
    _check_keys(src, start, {"position_mm"}, "start", "start")
    start_mm = _number(
        src, start, "position_mm", "start.position_mm", tbl="start", lo=pos_lo, hi=pos_hi
    )

    trajectory = data.get("trajectory")
    if trajectory is None:
        raise ScenarioError(f"{origin}: trajectory: missing table [trajectory]")
    _check_keys(src, trajectory, {"start_mm", "speed"}, "trajectory", "trajectory")
    traj_start = _number(
        src, trajectory, "start_mm", "trajectory.start_mm", tbl="trajectory", lo=pos_lo, hi=pos_hi
    )
    raw_speeds = trajectory.get("speed")
    if not isinstance(raw_speeds, list) or not raw_speeds:
        raise src.error(
            "trajectory.speed",
            f"{short(raw_speeds)}: give at least one [[trajectory.speed]] table",
            "trajectory",
        )
    speeds: list[SpeedChange] = []
    v_lo, v_hi = ranges.speed_mm_per_s
    for i, item in enumerate(raw_speeds):
        path = f"trajectory.speed[{i}]"
        _check_keys(src, item, {"at_s", "mm_per_s"}, path, "trajectory.speed")
        at_s = _number(
            src, item, "at_s", f"{path}.at_s", tbl="trajectory.speed", lo=0.0, hi=duration_s
        )
        v = _number(
            src, item, "mm_per_s", f"{path}.mm_per_s", tbl="trajectory.speed", lo=v_lo, hi=v_hi
        )
        assert at_s is not None and v is not None
        if speeds and at_s <= speeds[-1].at_s:
            raise src.error(
                f"{path}.at_s",
                f"{at_s} must be later than the previous change at {speeds[-1].at_s}",
                "trajectory.speed",
            )
        speeds.append(SpeedChange(at_s, v))
    if speeds[0].at_s != 0.0:
        raise src.error(
            "trajectory.speed[0].at_s", f"{speeds[0].at_s} must be 0.0", "trajectory.speed"
        )

    loads = []
    raw_loads = data.get("load", [])
    if not isinstance(raw_loads, list):
        raise src.error(
            "load",
            f"{short(raw_loads)} is not an array of tables; give "
            "[[load]] tables with force_kN and at_s or from_mm",
        )
    f_lo, f_hi = ranges.force_kN
    for i, item in enumerate(raw_loads):
        path = f"load[{i}]"
        _check_keys(src, item, {"at_s", "from_mm", "force_kN", "ramp_s"}, path, "load")
        force = _number(src, item, "force_kN", f"{path}.force_kN", tbl="load", lo=f_lo, hi=f_hi)
        at_s = _number(
            src, item, "at_s", f"{path}.at_s", tbl="load", lo=0.0, hi=duration_s, required=False
        )
        from_mm = _number(
            src,
            item,
            "from_mm",
            f"{path}.from_mm",
            tbl="load",
            lo=pos_lo,
            hi=pos_hi,
            required=False,
        )
        ramp_s = _number(
            src,
            item,
            "ramp_s",
            f"{path}.ramp_s",
            tbl="load",
            lo=0.0,
            hi=DURATION_MAX_S,
            required=False,
            default=0.0,
        )
        if (at_s is None) == (from_mm is None):
            raise src.error(f"{path}.force_kN", "give exactly one of at_s or from_mm", "load")
        assert force is not None and ramp_s is not None
        loads.append(LoadChange(force, at_s, from_mm, ramp_s))

    expect_raw = data.get("expect", {})
    allowed = {f.name for f in fields(Expect)}
    _check_keys(src, expect_raw, allowed, "expect", "expect")
    expect_values: dict[str, Any] = {}
    for key, value in expect_raw.items():
        if key == "safe_stop":
            if not isinstance(value, bool):
                raise src.error(f"expect.{key}", f"{short(value)} must be true or false", "expect")
            expect_values[key] = value
        else:
            hi = 1.0 if key == "saturated_fraction_max" else None
            expect_values[key] = _number(
                src, expect_raw, key, f"expect.{key}", tbl="expect", lo=0.0, hi=hi
            )
    faults = data.get("faults", {})
    if not isinstance(faults, dict):
        raise src.error("faults", f"{short(faults)} is not a table; give a [faults] table")
    _check_faults(src, faults)
    return Scenario(
        name=name,
        description=description,
        rig=rig,
        duration_s=duration_s,
        period_s=period_s,
        start_position_mm=float(start_mm),  # type: ignore[arg-type]
        trajectory_start_mm=float(traj_start),  # type: ignore[arg-type]
        speeds=tuple(speeds),
        loads=tuple(loads),
        expect=Expect(**expect_values),
        faults=faults,
        source=origin,
        controller_datasheet=controller_datasheet,
        rig_perturb=rig_perturb,
    )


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
