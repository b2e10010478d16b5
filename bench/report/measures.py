"""What each metric of a run means to a reader: its name in words, its SI unit, which way is
better, and the limit a run is judged against (as OpenHTF shows a measurement: value, limit,
margin, pass or fail).

The limits are those of the bench's judgement (``docs/hil.md``, "Outcomes"): the scenario's
``[expect]`` thresholds, the 2 mm site tolerance after the error first settled (unless the run
is expected to safe-stop), and in realtime the sync jitter (default one period) and the command
latency.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final, Literal

from bench.scenario.model import Expect
from bench.scenario.settling import SITE_TOLERANCE_MM

Better = Literal["lower", "higher", "either"]


@dataclass(frozen=True)
class MetricInfo:
    """``better``: ``lower`` or ``higher`` is better; ``either``: a change is a difference,
    neither better nor worse (the final position and the peak thrust: the errors and the time
    at a bound say how good they are)."""

    name: str
    label: str
    unit: str
    better: Better


METRICS: Final[Mapping[str, MetricInfo]] = {
    m.name: m
    for m in (
        MetricInfo("settle_time_s", "settle time", "s", "lower"),
        MetricInfo("final_error_mm", "final error |e|", "mm", "lower"),
        MetricInfo("rms_error_mm", "RMS error", "mm", "lower"),
        MetricInfo("max_error_mm", "max |e|", "mm", "lower"),
        MetricInfo("max_error_after_settle_mm", "max |e| after settling", "mm", "lower"),
        MetricInfo(
            "max_error_after_first_settle_mm", "max |e| after it first settled", "mm", "lower"
        ),
        MetricInfo("peak_thrust_kN", "peak thrust", "kN", "either"),
        MetricInfo("saturated_fraction", "time at a thrust bound", "", "lower"),
        MetricInfo("bound_switches", "switches between thrust bounds", "", "lower"),
        MetricInfo("final_position_mm", "final position", "mm", "either"),
        MetricInfo("dut_reference_offset_mm_max", "DUT's reference off the bench's", "mm", "lower"),
        MetricInfo("reference_offset_mm_max", "reference offset", "mm", "lower"),
        MetricInfo("site_tolerance_time_s", "time beyond the site tolerance", "s", "lower"),
        MetricInfo("command_latency_ms_p99", "command latency p99", "ms", "lower"),
        MetricInfo("sync_jitter_ms_max", "max sync jitter", "ms", "lower"),
        MetricInfo("missed_steps", "missed steps", "", "lower"),
    )
}

_UNITS: Final = (("_mm_per_s", "mm/s"), ("_kN", "kN"), ("_mm", "mm"), ("_ms", "ms"), ("_s", "s"))


def info(name: str) -> MetricInfo:
    """The metric's description; one not listed gets its unit from its name's suffix and is
    lower-is-better when it is an error, a time or a count of bad things."""
    if name in METRICS:
        return METRICS[name]
    stem = name.removesuffix("_max").removesuffix("_p99")
    unit = next((u for suffix, u in _UNITS if stem.endswith(suffix)), "")
    return MetricInfo(name, name.replace("_", " "), unit, "either")


def with_unit(value: float | None, unit: str) -> str:
    """``0.119 mm``, ``5.52 s``, ``—`` for None (4 significant digits)."""
    if value is None:
        return "—"
    text = f"{value:.4g}"
    return f"{text} {unit}" if unit else text


@dataclass(frozen=True)
class Measurement:
    """One metric of a run against its limit. ``passed`` is None when the metric is not
    judged; ``margin`` is limit - value (negative: by how much it failed)."""

    info: MetricInfo
    value: float | None
    limit: float | None
    passed: bool | None

    @property
    def margin(self) -> float | None:
        if self.limit is None or self.value is None:
            return None
        return self.limit - self.value


def limits(expect: Expect, realtime: bool, period_s: float) -> dict[str, float]:
    """The upper limit of each judged metric of a run with ``expect``."""
    out: dict[str, float] = {}
    for name, limit in (
        ("settle_time_s", expect.settle_time_s_max),
        ("final_error_mm", expect.final_error_mm_max),
        ("max_error_after_settle_mm", expect.max_error_after_settle_mm_max),
        ("rms_error_mm", expect.rms_error_mm_max),
        ("saturated_fraction", expect.saturated_fraction_max),
    ):
        if limit is not None:
            out[name] = float(limit)
    if not expect.safe_stop:
        out["max_error_after_first_settle_mm"] = SITE_TOLERANCE_MM
    if realtime:
        jitter = expect.sync_jitter_ms_max
        out["sync_jitter_ms_max"] = period_s * 1e3 if jitter is None else float(jitter)
        if expect.command_latency_ms_p99_max is not None:
            out["command_latency_ms_p99"] = float(expect.command_latency_ms_p99_max)
    return out


def measurements(
    metrics: Mapping[str, Any], expect: Expect, realtime: bool, period_s: float
) -> list[Measurement]:
    """Every metric of the run, the judged ones first (failed before passed), each with its
    limit and pass/fail; a judged metric never reached (None) failed, except the error after
    settling, which the settle time judges."""
    bounds = limits(expect, realtime, period_s)
    out = []
    for name, raw in metrics.items():
        value = float(raw) if isinstance(raw, int | float) and not isinstance(raw, bool) else None
        if value is not None and not math.isfinite(value):
            value = None
        limit = bounds.get(name)
        passed: bool | None = None
        if limit is not None:
            if value is None:
                passed = None if name == "max_error_after_first_settle_mm" else False
            else:
                passed = value <= limit
        out.append(Measurement(info(name), value, limit, passed))
    order = {False: 0, True: 1, None: 2}
    return sorted(out, key=lambda m: order[m.passed])
