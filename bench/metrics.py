"""Metrics and the verdict of a run, as pure functions of its time series.

The tracking error is ``e = encoder position - desired position`` (mm). The desired position is
the one the controller reports (``ControllerDiag.DesiredPosition``, its smoothed trajectory) when it
reports one, else the operator's piecewise-linear reference; the bench also reports how far the
controller's trajectory strays from the operator's (``reference_offset_mm_max``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from bench.scenario import Expect

SETTLE_BAND_MM = 0.5
FINAL_WINDOW_S = 5.0
SITE_TOLERANCE_MM = 2.0


@dataclass(frozen=True)
class Metrics:
    """What a control engineer compares between runs."""

    settle_time_s: float | None
    final_error_mm: float | None
    rms_error_mm: float | None
    max_error_mm: float | None
    max_error_after_settle_mm: float | None
    peak_thrust_kN: float | None
    saturated_fraction: float | None
    bound_switches: int
    final_position_mm: float | None
    reference_offset_mm_max: float | None
    site_tolerance_time_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _f(x: float | np.floating | None) -> float | None:
    return None if x is None else float(x)


def _stays_inside(e: np.ndarray, band_mm: float) -> int | None:
    """Index from which |e| < band to the end; None if the last sample is outside."""
    outside = np.flatnonzero(np.abs(e) >= band_mm)
    if outside.size == 0:
        return 0
    return int(outside[-1] + 1) if outside[-1] + 1 < e.size else None


def compute_metrics(
    t_s: np.ndarray,
    error_mm: np.ndarray,
    *,
    position_mm: np.ndarray | None = None,
    thrust_kN: np.ndarray | None = None,
    saturation: np.ndarray | None = None,
    reference_offset_mm: np.ndarray | None = None,
) -> Metrics:
    """Metrics of one run from samples at the feedback steps.

    :param t_s: sample times (s), increasing.
    :param error_mm: tracking error at each sample (NaN where no feedback arrived).
    :param saturation: 0 inside the thrust bounds, 1 at the lower, 2 at the upper bound.
    """
    t_s = np.asarray(t_s, dtype=float)
    e = np.asarray(error_mm, dtype=float)
    ok = np.isfinite(e)
    t, e = t_s[ok], e[ok]
    if e.size == 0:
        return Metrics(None, None, None, None, None, None, None, 0, None, None, None)
    settle_idx = _stays_inside(e, SETTLE_BAND_MM)
    settle_time = None if settle_idx is None else float(t[settle_idx])
    site_idx = _stays_inside(e, SITE_TOLERANCE_MM)
    site_time = None if site_idx is None else float(t[site_idx])
    window = t >= t[-1] - FINAL_WINDOW_S + 1e-9
    final = float(np.mean(np.abs(e[window])))
    after = e[settle_idx:] if settle_idx is not None else None
    rms = None if after is None else float(np.sqrt(np.mean(after**2)))
    max_after = None if after is None else float(np.max(np.abs(after)))
    peak = None
    if thrust_kN is not None and np.isfinite(thrust_kN).any():
        peak = float(np.nanmax(np.abs(thrust_kN)))
    sat_fraction = None
    switches = 0
    if saturation is not None and len(saturation):
        sat = np.asarray(saturation, dtype=float)
        sat = sat[np.isfinite(sat)]
        if sat.size:
            sat_fraction = float(np.mean(sat > 0))
            at_bound = sat[sat > 0]
            switches = int(np.count_nonzero(np.diff(at_bound) != 0))
    final_pos = None
    if position_mm is not None:
        pos = np.asarray(position_mm, dtype=float)
        pos = pos[np.isfinite(pos)]
        final_pos = float(pos[-1]) if pos.size else None
    offset = None
    if reference_offset_mm is not None:
        off = np.asarray(reference_offset_mm, dtype=float)
        off = off[np.isfinite(off)]
        offset = float(np.max(np.abs(off))) if off.size else None
    return Metrics(
        settle_time_s=settle_time,
        final_error_mm=final,
        rms_error_mm=rms,
        max_error_mm=float(np.max(np.abs(e))),
        max_error_after_settle_mm=max_after,
        peak_thrust_kN=peak,
        saturated_fraction=sat_fraction,
        bound_switches=switches,
        final_position_mm=final_pos,
        reference_offset_mm_max=offset,
        site_tolerance_time_s=site_time,
    )


def judge(metrics: Metrics, expect: Expect, *, safe_stop: bool,
          problems: list[str] | None = None) -> tuple[str, list[str]]:
    """``("pass" | "fail", failures in words)`` against the scenario's thresholds.

    :param problems: failures found by the run itself (a dead process, missing feedback).
    """
    failures = list(problems or [])

    def check(name: str, value: float | None, limit: float | None, unit: str) -> None:
        if limit is None:
            return
        if value is None:
            failures.append(f"{name} never reached (limit {limit} {unit})")
        elif value > limit:
            failures.append(f"{name} = {value:.4g} {unit} exceeds {limit} {unit}")

    check("settle_time_s", metrics.settle_time_s, expect.settle_time_s_max, "s")
    check("final_error_mm", metrics.final_error_mm, expect.final_error_mm_max, "mm")
    check("max_error_after_settle_mm", metrics.max_error_after_settle_mm,
          expect.max_error_after_settle_mm_max, "mm")
    check("rms_error_mm", metrics.rms_error_mm, expect.rms_error_mm_max, "mm")
    check("saturated_fraction", metrics.saturated_fraction, expect.saturated_fraction_max, "")
    if safe_stop and not expect.safe_stop:
        failures.append("the rig entered safe-stop")
    if expect.safe_stop and not safe_stop:
        failures.append("the rig was expected to enter safe-stop but did not")
    return ("fail" if failures else "pass"), failures
