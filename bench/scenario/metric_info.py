"""What each metric of a run is, in one table: its name in words, its SI unit, which way is
better, and the limit a run is judged against.

Everything that names a metric to a person reads it: the judge's reasons (their units), the
run report's measurements, ``bench compare``'s directions, the campaign report's axes and
columns. The limits are the judgement's (``docs/hil.md``, "Outcomes"): the scenario's
``[expect]`` thresholds, the 2 mm site tolerance after the error first settled (unless the run
is expected to safe-stop), and in realtime the sync jitter (default one period; beyond it the
bench overran) and the command latency. :func:`bench.run.metrics.judge` judges by
:func:`limits`, the reports show them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final, Literal

from bench.scenario.model import Expect
from bench.scenario.settling import SITE_TOLERANCE_MM

Better = Literal["lower", "higher", "either"]


@dataclass(frozen=True)
class MetricInfo:
    """``name``: the key in ``summary.json`` and the campaign table; ``label``: the quantity in
    words; ``unit``: its SI unit ("" for a count or a fraction). ``better``: ``lower`` or
    ``higher`` is better; ``either``: a change is a difference, neither better nor worse (the
    final position and the peak thrust: the errors and the time at a bound say how good they
    are)."""

    name: str
    label: str
    unit: str
    better: Better

    @property
    def axis(self) -> str:
        """The quantity and its unit as an axis or column reads them: ``final error / mm``."""
        return f"{self.label} / {self.unit}" if self.unit else self.label


METRICS: Final[Mapping[str, MetricInfo]] = {
    m.name: m
    for m in (
        MetricInfo("settle_time_s", "settling time", "s", "lower"),
        MetricInfo("final_error_mm", "final error", "mm", "lower"),
        MetricInfo("rms_error_mm", "RMS error after settling", "mm", "lower"),
        MetricInfo("max_error_mm", "max error", "mm", "lower"),
        MetricInfo("max_error_after_settle_mm", "max error after settling", "mm", "lower"),
        MetricInfo(
            "max_error_after_first_settle_mm", "max error after it first settled", "mm", "lower"
        ),
        MetricInfo("peak_thrust_kN", "peak thrust", "kN", "either"),
        MetricInfo("saturated_fraction", "share of time at a thrust bound", "", "lower"),
        MetricInfo("bound_switches", "switches between thrust bounds", "", "lower"),
        MetricInfo("final_position_mm", "final position", "mm", "either"),
        MetricInfo("dut_reference_offset_mm_max", "DUT's reference off the bench's", "mm", "lower"),
        MetricInfo("reference_offset_mm_max", "reference offset", "mm", "lower"),
        MetricInfo("site_tolerance_time_s", "settling time into the site tolerance", "s", "lower"),
        MetricInfo("command_latency_ms_p99", "command latency p99", "ms", "lower"),
        MetricInfo("sync_jitter_ms_max", "max sync jitter", "ms", "lower"),
        MetricInfo("missed_steps", "missed steps", "", "lower"),
    )
}

#: the metrics an ``[expect]`` key limits, each beside its key, in the order the judge checks
EXPECT_LIMITS: Final = (
    ("settle_time_s", "settle_time_s_max"),
    ("final_error_mm", "final_error_mm_max"),
    ("max_error_after_settle_mm", "max_error_after_settle_mm_max"),
    ("rms_error_mm", "rms_error_mm_max"),
    ("saturated_fraction", "saturated_fraction_max"),
)
#: judged against the site tolerance after the error first came inside the settle band
SITE_TOLERANCE_METRIC: Final = "max_error_after_first_settle_mm"
#: realtime only: the bench's own overrun (beyond it the run is invalid) and the DUT's latency
JITTER_METRIC: Final = "sync_jitter_ms_max"
LATENCY_METRIC: Final = "command_latency_ms_p99"

_UNITS: Final = (("_mm_per_s", "mm/s"), ("_kN", "kN"), ("_mm", "mm"), ("_ms", "ms"), ("_s", "s"))


def info(name: str) -> MetricInfo:
    """The metric's description; one not listed gets its unit from its name's suffix, its name
    in words as its label (without a closing unit) and no direction."""
    if name in METRICS:
        return METRICS[name]
    stem = name.removesuffix("_max").removesuffix("_p99")
    suffix, unit = next(((s, u) for s, u in _UNITS if stem.endswith(s)), ("", ""))
    words = name.removesuffix(suffix) if suffix and name.endswith(suffix) else name
    return MetricInfo(name, words.replace("_", " "), unit, "either")


def limits(expect: Expect, realtime: bool, period_s: float) -> dict[str, float]:
    """The upper limit of each judged metric of a run with ``expect`` (as the scenario gives
    it), in the order the judge checks them."""
    out: dict[str, float] = {}
    for name, key in EXPECT_LIMITS:
        limit = getattr(expect, key)
        if limit is not None:
            out[name] = limit
    if not expect.safe_stop:
        out[SITE_TOLERANCE_METRIC] = SITE_TOLERANCE_MM
    if realtime:
        jitter = expect.sync_jitter_ms_max
        out[JITTER_METRIC] = period_s * 1e3 if jitter is None else jitter
        if expect.command_latency_ms_p99_max is not None:
            out[LATENCY_METRIC] = expect.command_latency_ms_p99_max
    return out
