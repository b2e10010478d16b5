"""Each metric of a run beside its limit, its margin and pass or fail (as OpenHTF shows a
measurement: value, limit, margin, pass or fail).

What a metric is (its name in words, its unit, its direction) and the limit a run is judged
against come from :mod:`bench.scenario.metric_info`, the one table the judge reads too; this
module only sets the run's values against them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from bench.scenario.metric_info import SITE_TOLERANCE_METRIC, MetricInfo, info, limits
from bench.scenario.model import Expect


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
        limit = None if bounds.get(name) is None else float(bounds[name])
        passed: bool | None = None
        if limit is not None:
            if value is None:
                passed = None if name == SITE_TOLERANCE_METRIC else False
            else:
                passed = value <= limit
        out.append(Measurement(info(name), value, limit, passed))
    order = {False: 0, True: 1, None: 2}
    return sorted(out, key=lambda m: order[m.passed])
