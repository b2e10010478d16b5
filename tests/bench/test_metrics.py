"""Metrics, outcomes and the bench's reference against answers known by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.run.metrics import Findings, compute_metrics, judge, stuck_encoder
from bench.scenario.load import BUILTIN_DIR, Expect, load_scenario
from bench.scenario.reference import Reference
from bench.scenario.rigfile import load_bounds, rig_path
from protocol.errors import ConfigError


def test_settle_time_final_error_and_rms_at_sensor_resolution() -> None:
    t = np.arange(0, 60.01, 0.08)
    e = np.where(t < 12.0, -5.0 * (1 - t / 12.0) - 0.6, 0.1 * np.sin(t))
    m = compute_metrics(t, e)
    assert m.settle_time_s == pytest.approx(t[t >= 12.0][0], abs=1e-3)
    last = t >= t[-1] - 5.0 + 1e-9
    assert m.final_error_mm == pytest.approx(np.mean(np.abs(e[last])), abs=5e-4)
    after = e[t >= 12.0]
    assert m.rms_error_mm == pytest.approx(np.sqrt(np.mean(after**2)), abs=5e-4)
    assert m.max_error_mm == 5.6
    assert m.site_tolerance_time_s == pytest.approx(
        t[-5.0 * (1 - t / 12.0) - 0.6 > -2.0][0], abs=1e-3
    )
    for value in (m.final_error_mm, m.rms_error_mm, m.max_error_mm):
        assert value is not None and round(value, 3) == value  # no 1.8e-15 mm


@pytest.mark.parametrize(
    ("entered_s", "dwell_s", "settled"),
    [
        (55.0, 5.0, True),  # exactly the dwell left: settled
        (55.1, 5.0, False),  # one period short of the dwell: never settled
        (59.6, 5.0, False),  # the band entered in the last 0.4 s is not settling
        (59.6, 0.4, True),  # unless the scenario's dwell says so
        (0.0, 60.0, True),
    ],
)
def test_settled_needs_the_dwell_left_after_it(
    entered_s: float, dwell_s: float, settled: bool
) -> None:
    t = np.round(np.arange(0, 60.0 + 1e-9, 0.1), 6)
    e = np.where(t < entered_s - 1e-9, 1.81, 0.1)
    m = compute_metrics(t, e, settle_dwell_s=dwell_s)
    if settled:
        assert m.settle_time_s == pytest.approx(t[t >= entered_s - 1e-9][0], abs=1e-3)
        assert m.max_error_after_settle_mm == 0.1 and m.rms_error_mm == 0.1
    else:
        assert m.settle_time_s is None and m.max_error_after_settle_mm is None
        outcome, reasons = judge(m, Expect(settle_time_s_max=60.0), Findings())
        assert outcome == "fail" and "settling time never reached" in reasons[0]


def test_the_dwell_is_a_scenario_key_and_reaches_the_metrics(tmp_path: Path) -> None:
    body = (
        (BUILTIN_DIR / "exp1.toml")
        .read_text(encoding="utf-8")
        .replace("[expect]\n", "[expect]\nsettle_dwell_s = 0.4\n")
    )
    (tmp_path / "s.toml").write_text(body, encoding="utf-8")
    assert load_scenario(str(tmp_path / "s.toml")).expect.settle_dwell_s == 0.4
    assert load_scenario("exp1").expect.settle_dwell_s == 5.0
    bad = body.replace("settle_dwell_s = 0.4", "settle_dwell_s = -1.0")
    (tmp_path / "bad.toml").write_text(bad, encoding="utf-8")
    with pytest.raises(ConfigError, match="settle_dwell_s"):
        load_scenario(str(tmp_path / "bad.toml"))


def test_a_perfect_track_reports_zero_not_float_noise() -> None:
    t = np.arange(0, 10, 0.08)
    m = compute_metrics(t, np.full(t.size, 1.8e-15))
    assert m.final_error_mm == 0.0 and m.max_error_mm == 0.0


def test_never_settled_is_null_and_fails_by_default() -> None:
    t = np.arange(0, 10, 0.08)
    m = compute_metrics(t, np.full(t.size, 1.0))
    assert m.settle_time_s is None and m.rms_error_mm is None
    outcome, reasons = judge(m, Expect(settle_time_s_max=5.0), Findings())
    assert outcome == "fail" and "settling time never reached" in reasons[0]
    outcome, reasons = judge(m, Expect(), Findings())  # no [expect]: still a fail
    assert outcome == "fail" and "settle band" in reasons[0]


def test_without_expect_the_site_tolerance_after_the_first_settle_still_judges() -> None:
    t = np.arange(0, 20, 0.08)
    e = np.where((t > 10) & (t < 11), 2.5, 0.1)
    m = compute_metrics(t, e)
    assert m.max_error_after_first_settle_mm == 2.5
    outcome, reasons = judge(m, Expect(), Findings())
    assert outcome == "fail" and "2.0 mm site tolerance" in reasons[0]
    assert judge(compute_metrics(t, np.full(t.size, 0.1)), Expect(), Findings()) == ("pass", [])


def test_missing_samples_are_ignored_and_saturation_counted() -> None:
    t = np.arange(10) * 0.08
    e = np.array([1.0, np.nan, 0.6, 0.4, 0.1, np.nan, 0.0, 0.0, 0.1, 0.0])
    sat = np.array([2, 2, 1, 2, 0, 0, 0, 0, 0, 0])
    m = compute_metrics(t, e, saturation=sat, thrust_kN=np.linspace(0, 900, 10), settle_dwell_s=0.4)
    assert m.settle_time_s == pytest.approx(t[3])
    assert m.saturated_fraction == pytest.approx(0.4)
    assert m.bound_switches == 2  # upper -> lower -> upper
    assert m.peak_thrust_kN == pytest.approx(900)


def test_outcomes_rank_and_safe_stop() -> None:
    t = np.arange(0, 20, 0.08)
    m = compute_metrics(t, np.full(t.size, 0.1))
    assert judge(m, Expect(final_error_mm_max=0.2), Findings()) == ("pass", [])
    outcome, reasons = judge(
        m,
        Expect(final_error_mm_max=0.05),
        Findings(safe_stop=True, problems=(("fail", "the controller process died"),)),
    )
    assert outcome == "fail" and reasons[0] == "the controller process died"
    assert "final error 0.1 mm exceeds its limit 0.05 mm (final_error_mm)" in reasons
    assert "the rig entered safe-stop" in reasons
    assert judge(m, Expect(safe_stop=True), Findings(safe_stop=True))[0] == "pass"
    invalid = judge(
        m,
        Expect(final_error_mm_max=0.05),
        Findings(problems=(("fail", "x"), ("error", "terminated (SIGTERM)"))),
    )
    assert invalid == ("error", ["x", "terminated (SIGTERM)"])  # an invalid run judges nobody
    assert judge(m, Expect(), Findings(dut_fault="the controller latched Fault"))[0] == "fail"


def test_realtime_overrun_of_the_bench_is_an_error_and_slow_commands_a_fail() -> None:
    t = np.arange(0, 20, 0.08)
    e = np.full(t.size, 0.1)
    late = compute_metrics(
        t, e, jitter_ms=np.r_[np.zeros(t.size - 1), 358.0], latency_ms=np.full(t.size, 5.0)
    )
    outcome, reasons = judge(late, Expect(), Findings(realtime=True))
    assert outcome == "error" and "the bench overran" in reasons[0] and "358" in reasons[0]
    slow = compute_metrics(t, e, jitter_ms=np.full(t.size, 2.0), latency_ms=np.full(t.size, 30.0))
    assert (
        judge(slow, Expect(command_latency_ms_p99_max=40.0), Findings(realtime=True))[0] == "pass"
    )
    outcome, reasons = judge(slow, Expect(command_latency_ms_p99_max=20.0), Findings(realtime=True))
    assert outcome == "fail" and "command latency p99 30 ms exceeds its limit" in reasons[0]
    strict = judge(slow, Expect(sync_jitter_ms_max=1.0), Findings(realtime=True))
    assert strict[0] == "error"


def test_a_frozen_encoder_under_a_thrust_no_friction_holds_is_a_sensor_fault() -> None:
    steps = range(40)
    position = {k: 200.0 + 0.03 * min(k, 20) for k in steps}  # moves, then frozen from step 20
    active = dict.fromkeys(steps, 1)
    end = dict.fromkeys(steps, False)
    load = dict.fromkeys(steps, 300.0)
    held = stuck_encoder(position, active, end, dict.fromkeys(steps, 340.0), load, 60.0)
    assert held is None  # 40 kN over the load: friction (60 kN) can hold the machine
    pushed = stuck_encoder(position, active, end, dict.fromkeys(steps, 500.0), load, 60.0)
    assert pushed is not None and "stuck" in pushed and "from step 20 to 31" in pushed
    stopped = stuck_encoder(
        position, active, dict.fromkeys(steps, True), dict.fromkeys(steps, 500.0), load, 60.0
    )
    assert stopped is None  # at an end stop the machine cannot move


def test_the_reference_integrates_the_set_points_on_the_step_grid() -> None:
    r = Reference(205.0, [(0.0, 1.0), (4.8, 0.5), (6.0, 2.0)], 0.08)
    assert r.mm(4.8) == pytest.approx(209.8)
    assert r.mm(6.0) == pytest.approx(209.8 + 0.6)
    assert r.mm(7.0) == pytest.approx(210.4 + 2.0)
    late = Reference(205.0, [(0.0, 1.0), (5.01, 0.5)], 0.08)  # takes effect at step 63
    assert late.mm(63 * 0.08) == pytest.approx(205.0 + 63 * 0.08)
    assert late.mm(70 * 0.08) == pytest.approx(205.0 + 63 * 0.08 + 0.5 * 7 * 0.08)
    exp1 = load_scenario("exp1")
    assert exp1.reference_mm(30.0) == pytest.approx(235.0)  # the paper: 235 mm at 30 s


def test_the_rig_bounds_come_from_the_rig_file() -> None:
    lab = load_bounds(rig_path("lab"))
    assert lab.thrust_kN(31.5, 1) == pytest.approx(801.6, abs=0.1)
    assert (lab.saturation(0.0), lab.saturation(10.0), lab.saturation(31.5)) == (1, 0, 2)
    machine = load_bounds(rig_path("machine"))
    assert machine.thrust_kN(35.0, 0b1001) == pytest.approx(35e3 * machine.piston_area_m2 * 8)
