"""With the exact model (eq. 4) in continuous time, V3 (eq. 14) never increases.

The model has constant J1 (sigma1 = 0, the proof's assumption) and the controller eq. 10 with the
observer eq. 11 and the adaptation eq. 16 as implemented (tilde = estimate - true, z_hat in the J1
law, measured x2 in de1/dt), unbounded thrust and no projection. Scaled so that every term of V3
is of order one (the identity is unit-free): the integrator's error stays far below the decrease.
The same run with one sign of eq. 16 flipped makes V3 grow: the test can fail.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller import backstepping as bs
from controller.api import Measurement, Reference
from controller.lugre import LuGreParams

M, SIGMA0, SIGMA2, FC, FS, VS, LOAD = 1.0, 20.0, 1.0, 1.0, 1.5, 0.1, 2.0
K1, K2, GF, GJ1, GJ2, GZ = 1.0, 2.0, 1.0, 5.0, 1.0, 0.5
P = LuGreParams(
    k1_per_s=K1,
    k2_per_s=K2,
    sigma0_N_per_m=SIGMA0,
    coulomb_N=FC,
    stiction_N=FS,
    stribeck_m_per_s=VS,
)
J1, J2 = SIGMA0, SIGMA2  # sigma1 = 0: J1(x2) = sigma0 is constant


def reference(t: float) -> Reference:
    return Reference(0.2 * t + 0.05 * math.sin(t), 0.2 + 0.05 * math.cos(t), -0.05 * math.sin(t))


def rhs(t: float, y: np.ndarray, signs: tuple[float, float, float, float]) -> list[float]:
    x, v, z, f_hat, j1_hat, j2_hat, z_hat = y
    ref = reference(t)
    err = bs.errors(K1, Measurement(t, x, v, 0.0), ref)
    u = bs.feedback_N(M, K1, K2, err, ref) + f_hat + j1_hat * z_hat + j2_hat * v  # eq. 10
    a = abs(v) / P.g_m(v)
    dz = v - a * z
    dv = (u - LOAD - J1 * z - J2 * v) / M  # eq. 4 with sigma1 = 0
    e2 = err.e2_m_per_s
    s1, s2, s3, s4 = signs
    return [
        v,
        dv,
        dz,
        -s1 * GF * e2,
        -s2 * GJ1 * z_hat * e2,
        -s3 * GJ2 * v * e2,
        v - a * z_hat - s4 * GZ * e2,
    ]  # eq. 16 and the observer eq. 11


def v3(t: float, y: np.ndarray) -> float:
    x, v, z, f_hat, j1_hat, j2_hat, z_hat = y
    err = bs.errors(K1, Measurement(t, x, v, 0.0), reference(t))
    return (
        0.5 * (err.e1_m**2 + err.e2_m_per_s**2)
        + (f_hat - LOAD) ** 2 / (2 * M * GF)
        + (j1_hat - J1) ** 2 / (2 * M * GJ1)
        + (j2_hat - J2) ** 2 / (2 * M * GJ2)
        + J1 * (z_hat - z) ** 2 / (2 * M * GZ)
    )  # eq. 14 with lambda_i = m g_i


def v3_dot(t: float, y: np.ndarray) -> float:
    """Eq. 17: -k1 e1^2 - k2 e2^2 - (J1/lambda4) |x2|/g(x2) z_tilde^2."""
    x, v, z, _, _, _, z_hat = y
    err = bs.errors(K1, Measurement(t, x, v, 0.0), reference(t))
    return (
        -K1 * err.e1_m**2
        - K2 * err.e2_m_per_s**2
        - J1 / (M * GZ) * abs(v) / P.g_m(v) * (z_hat - z) ** 2
    )


Y0 = np.array([-0.3, 0.0, 0.0, 0.5, 12.0, 0.2, 0.02])


def _solve(signs: tuple[float, float, float, float]):
    return solve_ivp(
        rhs,
        (0.0, 30.0),
        Y0,
        args=(signs,),
        method="LSODA",
        rtol=1e-10,
        atol=1e-12,
        dense_output=True,
    )


def test_v3_does_not_increase() -> None:
    sol = _solve((1.0, 1.0, 1.0, 1.0))
    assert sol.success
    t = np.linspace(0.0, 30.0, 3001)
    values = np.array([v3(ti, sol.sol(ti)) for ti in t])
    assert values[0] > 1.0
    assert np.max(np.diff(values)) <= 1e-8 * values[0]
    assert values[-1] < 0.8 * values[0]  # and it really decreases


def test_v3_rate_is_eq_17() -> None:
    sol = _solve((1.0, 1.0, 1.0, 1.0))
    for ti in (0.5, 3.0, 10.0, 25.0):
        h = 1e-4
        numeric = (v3(ti + h, sol.sol(ti + h)) - v3(ti - h, sol.sol(ti - h))) / (2 * h)
        assert numeric == pytest.approx(v3_dot(ti, sol.sol(ti)), rel=1e-4, abs=1e-9)
        assert v3_dot(ti, sol.sol(ti)) <= 0.0


@pytest.mark.parametrize("flip", range(4))
def test_a_wrong_sign_in_eq_16_makes_v3_grow(flip: int) -> None:
    signs = [1.0, 1.0, 1.0, 1.0]
    signs[flip] = -1.0
    sol = _solve(tuple(signs))  # type: ignore[arg-type]
    t = np.linspace(0.0, 30.0, 3001)
    values = np.array([v3(ti, sol.sol(ti)) for ti in t])
    assert np.max(np.diff(values)) > 1e-4
