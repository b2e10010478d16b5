"""The desired trajectory: starts at the commanded position, C2 through speed changes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import trajectory as tr

P = tr.TrajectoryParams(speed_ramp_s=2.0)


def test_starts_at_the_commanded_position_and_speed() -> None:
    s = tr.start(0.0, 0.205, 1e-3)
    r = tr.evaluate(s, 0.0)
    assert (r.x_d_m, r.v_d_m_per_s, r.a_d_m_per_s2) == (0.205, 1e-3, 0.0)
    assert tr.evaluate(s, 10.0).x_d_m == pytest.approx(0.215, abs=1e-15)


def test_exp1_reaches_235_mm_at_30_s_and_then_blends_to_the_new_speed() -> None:
    s = tr.start(0.0, 0.205, 1e-3)
    s = tr.change_speed(P, s, 30.0, 0.33e-3)
    assert tr.evaluate(s, 30.0).x_d_m == pytest.approx(0.235, abs=1e-15)
    after = tr.evaluate(s, 40.0)
    assert after.v_d_m_per_s == pytest.approx(0.33e-3)
    assert after.a_d_m_per_s2 == 0.0
    # position = integral of the velocity profile (closed form agrees with quadrature)
    t = np.linspace(30.0, 40.0, 20001)
    v = np.array([tr.evaluate(s, x).v_d_m_per_s for x in t])
    assert after.x_d_m - 0.235 == pytest.approx(np.trapezoid(v, t), rel=1e-9)


def _jumps(s: tr.TrajectoryState, at: float, eps: float = 1e-9) -> tuple[float, float, float]:
    a, b = tr.evaluate(s, at - eps), tr.evaluate(s, at + eps)
    return (
        abs(b.x_d_m - a.x_d_m),
        abs(b.v_d_m_per_s - a.v_d_m_per_s),
        abs(b.a_d_m_per_s2 - a.a_d_m_per_s2),
    )


@settings(max_examples=60, deadline=None)
@given(
    v0=st.floats(-5e-3, 5e-3),
    v1=st.floats(-5e-3, 5e-3),
    v2=st.floats(-5e-3, 5e-3),
    t1=st.floats(0.1, 30.0),
    dt2=st.floats(0.05, 5.0),
)
def test_x_v_a_stay_continuous_even_with_a_change_mid_ramp(v0, v1, v2, t1, dt2) -> None:
    s = tr.start(0.0, 0.1, v0)
    s = tr.change_speed(P, s, t1, v1)
    s2 = tr.change_speed(P, s, t1 + dt2, v2)  # possibly in the middle of the first ramp
    for when, state in ((t1, s), (t1 + dt2, s2), (t1 + 2.0, s), (t1 + dt2 + 2.0, s2)):
        dx, dv, da = _jumps(state, when)
        # within 2 ns x, v and a move by at most |v|, |a|, |jerk| * 2 ns: no jumps
        assert dx < 1e-10 and dv < 1e-10 and da < 1e-9
    # the old segment and the new one agree at the moment of the second change
    a, b = tr.evaluate(s, t1 + dt2), tr.evaluate(s2, t1 + dt2)
    assert b.x_d_m == pytest.approx(a.x_d_m, abs=1e-15)
    assert b.v_d_m_per_s == pytest.approx(a.v_d_m_per_s, abs=1e-15)
    assert b.a_d_m_per_s2 == pytest.approx(a.a_d_m_per_s2, abs=1e-12)
    assert tr.evaluate(s2, t1 + dt2 + 2.5).v_d_m_per_s == pytest.approx(v2, abs=1e-15)


def test_acceleration_is_the_derivative_of_the_speed() -> None:
    s = tr.change_speed(P, tr.start(0.0, 0.2, 0.5e-3), 30.0, 1e-3)
    h = 1e-5
    for t in (30.3, 31.0, 31.7):
        dv = (tr.evaluate(s, t + h).v_d_m_per_s - tr.evaluate(s, t - h).v_d_m_per_s) / (2 * h)
        assert tr.evaluate(s, t).a_d_m_per_s2 == pytest.approx(dv, rel=1e-6)


def test_a_zero_ramp_is_a_step_in_speed() -> None:
    s = tr.change_speed(tr.TrajectoryParams(0.0), tr.start(0.0, 0.0, 1e-3), 5.0, 2e-3)
    assert tr.evaluate(s, 6.0).x_d_m == pytest.approx(0.005 + 0.002)


@settings(max_examples=60, deadline=None)
@given(
    v0=st.floats(-5e-3, 5e-3),
    v1=st.floats(-5e-3, 5e-3),
    v2=st.floats(-5e-3, 5e-3),
    t1=st.floats(0.1, 30.0),
    dt2=st.floats(0.05, 5.0),
)
def test_after_every_ramp_x_d_is_the_operators_unsmoothed_reference(v0, v1, v2, t1, dt2) -> None:
    """No lasting offset against the bench's piecewise-linear r(t), also after a change that
    arrives mid-ramp."""
    s = tr.change_speed(P, tr.start(0.0, 0.1, v0), t1, v1)
    s = tr.change_speed(P, s, t1 + dt2, v2)
    t_end = t1 + dt2 + 2.0 + 3.0
    unsmoothed = 0.1 + v0 * t1 + v1 * dt2 + v2 * (t_end - t1 - dt2)
    assert tr.evaluate(s, t_end).x_d_m == pytest.approx(unsmoothed, abs=1e-12)


def test_sim1_blend_leaves_no_offset_and_stays_c2() -> None:
    s = tr.change_speed(P, tr.start(0.0, 0.01, 1e-3), 40.0, 0.5e-3)
    assert tr.evaluate(s, 42.0).x_d_m == pytest.approx(0.01 + 0.040 + 0.001, abs=1e-15)
    assert tr.evaluate(s, 42.0).a_d_m_per_s2 == pytest.approx(0.0, abs=1e-15)
    assert _jumps(s, 42.0)[2] < 1e-9
