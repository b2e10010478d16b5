"""Metrics and verdicts against series whose answers are known by hand."""

from __future__ import annotations

import numpy as np
import pytest

from bench.metrics import compute_metrics, judge
from bench.scenario import Expect


def test_settle_time_final_error_and_rms() -> None:
    t = np.arange(0, 60.01, 0.08)
    e = np.where(t < 12.0, -5.0 * (1 - t / 12.0) - 0.6, 0.1 * np.sin(t))
    m = compute_metrics(t, e)
    assert m.settle_time_s == pytest.approx(t[t >= 12.0][0])
    last = t >= t[-1] - 5.0 + 1e-9
    assert m.final_error_mm == pytest.approx(np.mean(np.abs(e[last])))
    after = e[t >= 12.0]
    assert m.rms_error_mm == pytest.approx(np.sqrt(np.mean(after**2)))
    assert m.max_error_mm == pytest.approx(5.6)
    assert m.site_tolerance_time_s == pytest.approx(t[-5.0 * (1 - t / 12.0) - 0.6 > -2.0][0])


def test_never_settled_is_null_and_fails_the_verdict() -> None:
    t = np.arange(0, 10, 0.08)
    m = compute_metrics(t, np.full(t.size, 1.0))
    assert m.settle_time_s is None and m.rms_error_mm is None
    verdict, failures = judge(m, Expect(settle_time_s_max=5.0), safe_stop=False)
    assert verdict == "fail" and "settle_time_s never reached" in failures[0]


def test_missing_samples_are_ignored_and_saturation_counted() -> None:
    t = np.arange(10) * 0.08
    e = np.array([1.0, np.nan, 0.6, 0.4, 0.1, np.nan, 0.0, 0.0, 0.1, 0.0])
    sat = np.array([2, 2, 1, 2, 0, 0, 0, 0, 0, 0])
    m = compute_metrics(t, e, saturation=sat, thrust_kN=np.linspace(0, 900, 10))
    assert m.settle_time_s == pytest.approx(t[3])
    assert m.saturated_fraction == pytest.approx(0.4)
    assert m.bound_switches == 2  # upper -> lower -> upper
    assert m.peak_thrust_kN == pytest.approx(900)


def test_verdict_thresholds_and_safe_stop() -> None:
    t = np.arange(0, 20, 0.08)
    m = compute_metrics(t, np.full(t.size, 0.1))
    assert judge(m, Expect(final_error_mm_max=0.2), safe_stop=False) == ("pass", [])
    verdict, failures = judge(m, Expect(final_error_mm_max=0.05), safe_stop=True,
                              problems=["the controller process died"])
    assert verdict == "fail"
    assert failures[0] == "the controller process died"
    assert any("final_error_mm = 0.1 mm exceeds 0.05 mm" in f for f in failures)
    assert "the rig entered safe-stop" in failures
    assert judge(m, Expect(safe_stop=True), safe_stop=True)[0] == "pass"
