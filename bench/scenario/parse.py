"""Validation of the scenario TOML format (``docs/scenarios.md``) into a
:class:`~bench.scenario.model.Scenario`.

Every error is one line that names the key and, where the key is in the file, its line. The
ranges of the values the bus carries come from the DBC (:func:`dbc_ranges`), never hard-coded.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, fields
from typing import Any

from bench.scenario.model import Expect, LoadChange, Scenario, SpeedChange
from bench.scenario.perturb import parse_factors
from bench.scenario.toml_checks import (
    Source,
    as_table,
    check_keys,
    nonempty_string,
    number,
    too_deep,
)
from protocol.errors import ConfigError, ScenarioError
from protocol.files import parse_toml, shipped_names
from protocol.tables import short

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
    "realtime",
}


def _rig(src: Source, data: dict[str, Any]) -> tuple[str, dict[str, float]]:
    """``rig = "lab"``, or a ``[rig]`` table with ``name`` and an optional ``[rig.perturb]``."""
    raw = data.get("rig")
    from bench.scenario.node_inputs import rigs_dir

    names = ", ".join(shipped_names(rigs_dir()))
    what = f"must name a rig parameter set ({names}) or a rig TOML path"
    if not isinstance(raw, dict):
        rig = nonempty_string(src, data, "rig", "rig", None, what)
        assert rig is not None
        return rig, {}
    check_keys(src, raw, {"name", "perturb"}, "rig", "rig")
    rig = nonempty_string(src, raw, "name", "rig.name", "rig", what)
    assert rig is not None
    perturb = as_table(
        src, raw.get("perturb", {}), "rig.perturb", "give 'section.key' = factor", "rig"
    )
    try:
        factors = parse_factors(perturb, "rig.perturb")
    except ConfigError as err:  # "rig.perturb: <key>: ..." -> the key's line
        parts = str(err).split(": ", 2)
        line = src.where(parts[1], "rig.perturb") if len(parts) == 3 else src.origin
        raise ScenarioError(f"{line}: {err}") from None
    return rig, factors


def _check_faults(src: Source, faults: dict[str, Any]) -> None:
    """The top level and the bus table of ``[faults]``, errors at the key's line (the rig table
    is checked by the rig emulator before the run)."""
    from bench.scenario.fault_tables import check_faults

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


def _speeds(
    src: Source, trajectory: dict[str, Any], duration_s: float, ranges: _Ranges
) -> list[SpeedChange]:
    """The ``[[trajectory.speed]]`` changes: the first at 0 s, each later than the one before."""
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
        check_keys(src, item, {"at_s", "mm_per_s"}, path, "trajectory.speed")
        at_s = number(
            src, item, "at_s", f"{path}.at_s", tbl="trajectory.speed", lo=0.0, hi=duration_s
        )
        v = number(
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
    return speeds


def _loads(
    src: Source, data: dict[str, Any], duration_s: float, ranges: _Ranges
) -> list[LoadChange]:
    """The ``[[load]]`` changes, each by time (``at_s``) or by position (``from_mm``)."""
    pos_lo, pos_hi = ranges.position_mm
    loads: list[LoadChange] = []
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
        check_keys(src, item, {"at_s", "from_mm", "force_kN", "ramp_s"}, path, "load")
        force = number(src, item, "force_kN", f"{path}.force_kN", tbl="load", lo=f_lo, hi=f_hi)
        at_s = number(
            src, item, "at_s", f"{path}.at_s", tbl="load", lo=0.0, hi=duration_s, required=False
        )
        from_mm = number(
            src,
            item,
            "from_mm",
            f"{path}.from_mm",
            tbl="load",
            lo=pos_lo,
            hi=pos_hi,
            required=False,
        )
        ramp_s = number(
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
    return loads


def _expect(src: Source, data: dict[str, Any]) -> Expect:
    """The ``[expect]`` thresholds (``None``: not judged)."""
    expect_raw = data.get("expect", {})
    allowed = {f.name for f in fields(Expect)}
    check_keys(src, expect_raw, allowed, "expect", "expect")
    expect_values: dict[str, Any] = {}
    for key, value in expect_raw.items():
        if key == "safe_stop":
            if not isinstance(value, bool):
                raise src.error(f"expect.{key}", f"{short(value)} must be true or false", "expect")
            expect_values[key] = value
        else:
            hi = 1.0 if key == "saturated_fraction_max" else None
            expect_values[key] = number(
                src, expect_raw, key, f"expect.{key}", tbl="expect", lo=0.0, hi=hi
            )
    return Expect(**expect_values)


def _realtime(src: Source, data: dict[str, Any]) -> tuple[bool, tuple[int, ...]]:
    """``[realtime]``: ``rt`` (true: the realtime profile, as ``--rt``) and ``cpus`` (cores)."""
    table = as_table(
        src, data.get("realtime", {}), "realtime", "give a [realtime] table with rt and cpus", None
    )
    check_keys(src, table, {"rt", "cpus"}, "realtime", "realtime")
    rt = table.get("rt", False)
    if not isinstance(rt, bool):
        raise src.error("realtime.rt", f"{short(rt)} must be true or false", "realtime")
    cpus = table.get("cpus", [])
    if not isinstance(cpus, list) or not all(
        isinstance(c, int) and not isinstance(c, bool) and 0 <= c < 4096 for c in cpus
    ):
        raise src.error(
            "realtime.cpus", f"{short(cpus)} must be a list of core numbers, e.g. [1]", "realtime"
        )
    return rt, tuple(cpus)


def parse_scenario(text: str, origin: str = "<scenario>") -> Scenario:
    """Validate scenario TOML ``text``; ``origin`` names it in error messages.

    :raises ScenarioError: a syntax error, unknown or missing key, or a value out of range; the
        message is one line: ``origin:line: key: what is wrong; valid: ...``.
    """
    src = Source(text, origin)
    try:
        data = parse_toml(text, origin)
    except ConfigError as err:
        raise ScenarioError(str(err)) from err
    if too_deep(data, NESTING_MAX):
        raise ScenarioError(f"{origin}: nested deeper than {NESTING_MAX} tables/arrays")
    ranges = dbc_ranges()
    pos_lo, pos_hi = ranges.position_mm
    check_keys(src, data, _TOP_KEYS, "", None)
    name = data.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]{1,100}", name):
        raise src.error("name", f"{short(name)} must be a word of 1-100 letters, digits, _ . -")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise src.error("description", f"{short(description)} must be a string")
    from bench.scenario.node_inputs import configs_dir

    controller_datasheet = nonempty_string(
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
    period_s = number(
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
    duration_s = number(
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
    check_keys(src, start, {"position_mm"}, "start", "start")
    start_mm = number(
        src, start, "position_mm", "start.position_mm", tbl="start", lo=pos_lo, hi=pos_hi
    )

    trajectory = data.get("trajectory")
    if trajectory is None:
        raise ScenarioError(f"{origin}: trajectory: missing table [trajectory]")
    check_keys(src, trajectory, {"start_mm", "speed"}, "trajectory", "trajectory")
    traj_start = number(
        src, trajectory, "start_mm", "trajectory.start_mm", tbl="trajectory", lo=pos_lo, hi=pos_hi
    )
    speeds = _speeds(src, trajectory, duration_s, ranges)

    loads = _loads(src, data, duration_s, ranges)
    expect = _expect(src, data)
    faults = data.get("faults", {})
    if not isinstance(faults, dict):
        raise src.error("faults", f"{short(faults)} is not a table; give a [faults] table")
    _check_faults(src, faults)
    rt, rt_cpus = _realtime(src, data)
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
        expect=expect,
        faults=faults,
        source=origin,
        controller_datasheet=controller_datasheet,
        rig_perturb=rig_perturb,
        rt=rt,
        rt_cpus=rt_cpus,
    )
