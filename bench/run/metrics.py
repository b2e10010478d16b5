"""Metrics and the outcome of a run, as pure functions of what the bench measured itself.

The tracking error is e_k = encoder position_k - r(t_k), with r the bench's own reference from
the scenario (:mod:`bench.scenario.reference`). Thrust, saturation and bound switches come from the
thrust the controller actually commanded (``ThrustCmd``) against the rig's bounds. The controller's
diagnostics only feed ``dut_reference_offset_mm_max`` (how far the trajectory it reports strays
from the bench's), never the outcome. Every figure is rounded to what the sensors resolve.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from bench.scenario.load import Expect
from bench.scenario.metric_info import (
    EXPECT_LIMITS,
    JITTER_METRIC,
    LATENCY_METRIC,
    SITE_TOLERANCE_METRIC,
    info,
    limits,
)
from bench.scenario.settling import (
    SETTLE_BAND_MM,
    SETTLE_DWELL_S,
    SITE_TOLERANCE_MM,
    settle_index,
)

FINAL_WINDOW_S = 5.0
#: resolution of the reported figures: a fifth of an encoder count (0.005 mm), the DBC's
#: 0.001 MPa on the largest rig (~0.8 kN), a millisecond
LENGTH_MM = 1e-3
FORCE_KN = 0.1
FRACTION = 1e-4
TIME_S = 1e-3
TIME_MS = 1e-3

OUTCOMES = ("pass", "fail", "config-error", "error")
EXIT_CODES = {"pass": 0, "fail": 1, "config-error": 2, "error": 3}
_RANK = {"pass": 0, "fail": 1, "error": 2, "config-error": 3}


@dataclass(frozen=True)
class Metrics:
    """What a control engineer compares between runs."""

    settle_time_s: float | None
    final_error_mm: float | None
    rms_error_mm: float | None
    max_error_mm: float | None
    max_error_after_settle_mm: float | None
    max_error_after_first_settle_mm: float | None
    peak_thrust_kN: float | None
    saturated_fraction: float | None
    bound_switches: int
    final_position_mm: float | None
    dut_reference_offset_mm_max: float | None
    site_tolerance_time_s: float | None = None
    command_latency_ms_p99: float | None = None
    sync_jitter_ms_max: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _round(x: float | np.floating | None, step: float) -> float | None:
    if x is None or not np.isfinite(x):
        return None
    digits = max(0, round(-np.log10(step)))
    value = round(round(float(x) / step) * step, digits)
    return 0.0 if value == 0 else value  # no -0.0


def _percentile(values: np.ndarray, q: float) -> float | None:
    v = values[np.isfinite(values)]
    return float(np.percentile(v, q)) if v.size else None


def compute_metrics(
    t_s: np.ndarray,
    error_mm: np.ndarray,
    *,
    position_mm: np.ndarray | None = None,
    thrust_kN: np.ndarray | None = None,
    saturation: np.ndarray | None = None,
    dut_reference_offset_mm: np.ndarray | None = None,
    latency_ms: np.ndarray | None = None,
    jitter_ms: np.ndarray | None = None,
    settle_dwell_s: float = SETTLE_DWELL_S,
) -> Metrics:
    """Metrics of one run from samples at the feedback steps.

    :param t_s: sample times (s), increasing.
    :param error_mm: e_k (NaN where no feedback arrived).
    :param thrust_kN: the commanded thrust (NaN where no enabled command arrived).
    :param saturation: 0 inside the rig's thrust bounds, 1 at the lower, 2 at the upper bound.
    :param settle_dwell_s: settled (and inside the site tolerance) only with at least this much
        of the run left after it (:func:`settle_index`).
    """
    t_all = np.asarray(t_s, dtype=float)
    e_all = np.asarray(error_mm, dtype=float)
    ok = np.isfinite(e_all)
    t, e = t_all[ok], e_all[ok]
    latency = np.asarray([] if latency_ms is None else latency_ms, dtype=float)
    jitter = np.asarray([] if jitter_ms is None else jitter_ms, dtype=float)
    timing = {
        "command_latency_ms_p99": _round(_percentile(latency, 99), TIME_MS),
        "sync_jitter_ms_max": _round(float(np.max(jitter)) if jitter.size else None, TIME_MS),
    }
    if e.size == 0:
        return Metrics(
            None, None, None, None, None, None, None, None, 0, None, None, None, **timing
        )
    settle_idx = settle_index(t, e, SETTLE_BAND_MM, settle_dwell_s)
    site_idx = settle_index(t, e, SITE_TOLERANCE_MM, settle_dwell_s)
    window = t >= t[-1] - FINAL_WINDOW_S + 1e-9
    after = e[settle_idx:] if settle_idx is not None else None
    first_in = np.flatnonzero(np.abs(e) < SETTLE_BAND_MM)
    after_first = e[first_in[0] :] if first_in.size else None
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
    if dut_reference_offset_mm is not None:
        off = np.asarray(dut_reference_offset_mm, dtype=float)
        off = off[np.isfinite(off)]
        offset = float(np.max(np.abs(off))) if off.size else None
    return Metrics(
        settle_time_s=None if settle_idx is None else _round(t[settle_idx], TIME_S),
        final_error_mm=_round(np.mean(np.abs(e[window])), LENGTH_MM),
        rms_error_mm=None if after is None else _round(np.sqrt(np.mean(after**2)), LENGTH_MM),
        max_error_mm=_round(np.max(np.abs(e)), LENGTH_MM),
        max_error_after_settle_mm=None
        if after is None
        else _round(np.max(np.abs(after)), LENGTH_MM),
        max_error_after_first_settle_mm=None
        if after_first is None
        else _round(np.max(np.abs(after_first)), LENGTH_MM),
        peak_thrust_kN=_round(peak, FORCE_KN),
        saturated_fraction=_round(sat_fraction, FRACTION),
        bound_switches=switches,
        final_position_mm=_round(final_pos, LENGTH_MM),
        dut_reference_offset_mm_max=_round(offset, LENGTH_MM),
        site_tolerance_time_s=None if site_idx is None else _round(t[site_idx], TIME_S),
        **timing,
    )


@dataclass(frozen=True)
class Findings:
    """What the run itself found, besides the metrics (each an (outcome, reason) or a flag)."""

    safe_stop: bool = False
    dut_fault: str | None = None
    sensor_fault: str | None = None
    problems: tuple[tuple[str, str], ...] = ()  # (outcome, reason): deaths, aborts, signals
    realtime: bool = False
    period_s: float = 0.08


def judge(metrics: Metrics, expect: Expect, findings: Findings) -> tuple[str, list[str]]:
    """``(outcome, reasons)``: the worst of the problems found and the failed expectations.

    Without ``[expect]`` a run still fails on a safe-stop, a latched controller fault, a dead
    controller, a sensor fault, or |e| beyond the 2 mm site tolerance after it first settled.
    In realtime a sync later than the bench's limit (``sync_jitter_ms_max``, default one period)
    is the bench's overrun: ``error``, and the timing expectations are then not judged. The
    limits are :func:`bench.scenario.metric_info.limits`, the ones the reports show.
    """
    reasons: list[tuple[str, str]] = list(findings.problems)
    bounds = limits(expect, findings.realtime, findings.period_s)
    if findings.realtime:
        limit = bounds[JITTER_METRIC]
        jitter = metrics.sync_jitter_ms_max
        if jitter is not None and jitter > limit:
            reasons.append(
                (
                    "error",
                    f"the bench overran: a sync went out {jitter:.4g} ms late, "
                    f"beyond its limit {limit:g} ms ({JITTER_METRIC}); the realtime "
                    "run is invalid",
                )
            )
    if any(kind in ("error", "config-error") for kind, _ in reasons):
        return _worst(reasons)  # an invalid run: its figures judge nobody

    def fail(text: str) -> None:
        reasons.append(("fail", text))

    def check(name: str) -> None:
        limit, value, what = bounds.get(name), getattr(metrics, name), info(name)
        if limit is None:
            return
        if value is None:  # the key names the scenario's [expect] limit it is judged by
            fail(f"{what.label} never reached (limit {limit} {what.unit}; {name})")
        elif value > limit:
            fail(
                f"{what.label} {value:.4g} {what.unit} exceeds its limit {limit} {what.unit} "
                f"({name})"
            )

    for name, _key in EXPECT_LIMITS:
        check(name)
    if findings.safe_stop and not expect.safe_stop:
        fail("the rig entered safe-stop")
    if expect.safe_stop and not findings.safe_stop:
        fail("the rig was expected to enter safe-stop but did not")
    if findings.dut_fault:
        fail(findings.dut_fault)
    if findings.sensor_fault:
        fail(findings.sensor_fault)
    site = bounds.get(SITE_TOLERANCE_METRIC)  # none when the run is expected to safe-stop
    if site is not None and not findings.safe_stop:
        if metrics.max_error_after_first_settle_mm is None and metrics.max_error_mm is not None:
            fail(f"the error never came inside the {SETTLE_BAND_MM} mm settle band")
        elif (
            metrics.max_error_after_first_settle_mm is not None
            and metrics.max_error_after_first_settle_mm > site
        ):
            fail(
                f"|e| reached {metrics.max_error_after_first_settle_mm:.4g} mm after it first "
                f"settled, beyond the {site} mm site tolerance"
            )
    if findings.realtime:
        check(LATENCY_METRIC)
    return _worst(reasons)


def _worst(reasons: list[tuple[str, str]]) -> tuple[str, list[str]]:
    outcome = "pass"
    for kind, _ in reasons:
        if _RANK[kind] > _RANK[outcome]:
            outcome = kind
    return outcome, [text for _, text in reasons]


def stuck_encoder(
    position_mm: Mapping[int, float],
    active: Mapping[int, float],
    end_stop: Mapping[int, float],
    thrust_kN: Mapping[int, float],
    load_kN: Mapping[int, float],
    stiction_kN: float,
    window: int = 12,
    margin: float = 1.2,
) -> str | None:
    """A sensor fault, from the evidence: the encoder reading frozen for ``window`` steps while
    the rig applied a commanded thrust that differs from the load by more than ``margin`` times
    the static friction F_S (no friction can hold the machine then: it must move)."""
    run_start, run_value, count = None, None, 0
    for k in sorted(position_mm):
        x = position_mm[k]
        u = thrust_kN.get(k - 1)  # the command applied during the period before sample k
        f = load_kN.get(k)
        pushed = (
            u is not None
            and f is not None
            and active.get(k) == 1
            and not end_stop.get(k, False)
            and abs(u - f) > margin * stiction_kN
        )
        if pushed and x == run_value:
            count += 1
        elif pushed:
            run_start, run_value, count = k, x, 1
        else:
            run_start, run_value, count = None, None, 0
        if count >= window and run_start is not None:
            assert u is not None and f is not None
            return (
                f"sensor fault: the encoder reads {x:.3f} mm from step {run_start} to {k} "
                f"while the commanded thrust ({u:.0f} kN) and the load ({f:.0f} kN) differ "
                f"by more than the static friction ({stiction_kN:.0f} kN) can hold: the "
                "encoder is stuck"
            )
    return None
