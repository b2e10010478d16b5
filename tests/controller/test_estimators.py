"""Velocity estimators on the quantised encoder: better than the paper's finite difference."""

from __future__ import annotations

import numpy as np
import pytest

from controller.estimators import AlphaBeta, FiniteDifference, Kalman, make_estimator

Q = 5e-6  # encoder count
T = 0.08


def _velocities(est, speed: float, n: int = 600, offset: float = 1.3e-6) -> np.ndarray:
    x = 0.2 + offset + speed * T * np.arange(n)
    counts = np.round(x / Q) * Q
    state = est.initial_state(counts[0])
    out = [0.0]
    for z in counts[1:]:
        state, v = est.step(state, z, T)
        out.append(v)
    return np.array(out)


def test_one_count_of_finite_difference_is_0_0625_mm_per_s() -> None:
    fd = FiniteDifference()
    s = fd.initial_state(0.0)
    _, v = fd.step(s, Q, T)
    assert v == pytest.approx(0.0625e-3)


@pytest.mark.parametrize("speed", [0.33e-3, 0.47e-3, 1.03e-3])  # not whole counts per period
@pytest.mark.parametrize("est", [Kalman(), AlphaBeta(0.5, 0.1)], ids=lambda e: e.name)
def test_smoother_than_the_finite_difference_at_constant_speed(est, speed: float) -> None:
    fd = _velocities(FiniteDifference(), speed)[200:] - speed
    better = _velocities(est, speed)[200:] - speed
    assert np.sqrt(np.mean(fd**2)) > 0.02e-3  # the quantisation noise really is there
    assert np.sqrt(np.mean(better**2)) < np.sqrt(np.mean(fd**2)) / 3
    assert abs(np.mean(better)) < 2e-6  # unbiased


@pytest.mark.parametrize("est", [FiniteDifference(), Kalman(), AlphaBeta()], ids=lambda e: e.name)
def test_follows_a_speed_change(est) -> None:
    x = [0.0]
    for k in range(1, 300):
        x.append(x[-1] + (1e-3 if k > 100 else 0.33e-3) * T)
    state = est.initial_state(x[0])
    for z in x[1:]:
        state, v = est.step(state, round(z / Q) * Q, T)
    assert v == pytest.approx(1e-3, abs=0.07e-3)


def test_zero_dt_keeps_the_state() -> None:
    for est in (FiniteDifference(), Kalman(), AlphaBeta()):
        s = est.initial_state(0.1)
        _, v = est.step(s, 0.2, 0.0)
        assert v == 0.0


def test_make_estimator_by_name_and_table() -> None:
    assert isinstance(make_estimator(None), FiniteDifference)
    k = make_estimator(
        {"estimator": "kalman", "acceleration_std_m_per_s2": 1e-3}, resolution_m=1e-6
    )
    assert isinstance(k, Kalman) and k.resolution_m == 1e-6
    assert isinstance(make_estimator("alpha-beta"), AlphaBeta)
