"""The bristle observer (eq. 11) advanced exactly: stable at every speed the rigs can reach."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller.config import load_config
from controller.lugre import LuGreParams, observer_step, observer_step_euler
from controller.registry import build_loop

T = 0.08


def _nominal(rig: str, law: str) -> LuGreParams:
    return build_loop(law, load_config(rig)).law.params


CASES = [(rig, law) for rig in ("lab", "machine") for law in ("lugre", "lugre-tuned")]


@pytest.mark.parametrize(("rig", "law"), CASES)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_exact_update_is_stable_at_the_top_speed(rig: str, law: str, sign: float) -> None:
    p = _nominal(rig, law)
    v = sign * load_config(rig).top_speed_m_per_s
    assert abs(v) > 0
    g = p.g_m(v)
    z = 0.0
    zs = []
    for _ in range(200):
        z = observer_step(p, z, v, 0.0, T)
        zs.append(z)
    zs_a = np.array(zs)
    assert np.all(np.abs(zs_a) <= g * (1 + 1e-12))  # never beyond the steady deflection
    assert np.all(np.diff(sign * zs_a) >= -1e-18)  # monotone, no overshoot
    assert zs_a[-1] == pytest.approx(sign * g, rel=1e-9)  # settles to g(v) sgn(v)


def test_explicit_euler_diverges_where_the_exact_update_does_not() -> None:
    """The trap: Euler's factor 1 - |v| T / g(v) is below -1 once |v| T / g(v) > 2."""
    p = _nominal("lab", "lugre-tuned")
    v = load_config("lab").top_speed_m_per_s
    assert abs(v) * T / p.g_m(v) > 2  # 267 on the lab rig
    threshold = 2 * p.g_m(3e-4) / T  # divergence speed near the Stribeck velocity
    assert threshold < 0.5e-3  # already below the experiments' 0.5-1 mm/s
    z_euler = z_exact = 0.0
    for _ in range(20):
        z_euler = observer_step_euler(p, z_euler, v, 0.0, T)
        z_exact = observer_step(p, z_exact, v, 0.0, T)
    assert abs(z_euler) > 1e6 * p.g_m(v)
    assert abs(z_exact) <= p.g_m(v)


def test_with_injection_the_update_stays_bounded() -> None:
    """Random speeds up to the top speed and injections: exact stays small, Euler explodes."""
    p = _nominal("lab", "lugre")
    rng = np.random.default_rng(3)
    z = z_euler = 0.0
    for _ in range(2000):
        v = rng.uniform(-1, 1) * load_config("lab").top_speed_m_per_s
        h = rng.uniform(-1, 1) * 1e-3
        z = observer_step(p, z, v, h, T)
        z_euler = observer_step_euler(p, z_euler, v, h, T)
        assert abs(z) < 0.01  # 10 mm: far above g(v), far below any blow-up
    assert not (abs(z_euler) < 1.0)  # inf/nan or huge


@pytest.mark.parametrize("v", [1e-5, 3e-4, 1e-3, -2e-3])
def test_exact_update_matches_a_fine_integration(v: float) -> None:
    p = _nominal("machine", "lugre")
    z0, h = 2e-5, -3e-5

    def rhs(_t: float, y: list[float]) -> list[float]:
        return [v - abs(v) / p.g_m(v) * y[0] + h]

    ref = solve_ivp(rhs, (0.0, T), [z0], rtol=1e-12, atol=1e-16).y[0, -1]
    assert observer_step(p, z0, v, h, T) == pytest.approx(ref, rel=1e-8, abs=1e-15)
    assert observer_step(p, z0, 0.0, h, T) == pytest.approx(z0 + h * T)
