"""The bristle observer of eq. 11 over one control period.

dz_hat/dt = x2 - |x2|/g(x2) z_hat + h, with sigma0 g(v) = F_C + (F_S - F_C) exp(-(v/v_s)^2). Over
one period with x2 and h held it is linear with constant coefficients and is advanced *exactly*:
z_hat(T) = z_hat e^{-aT} + (x2 + h)(1 - e^{-aT})/a, a = |x2|/g. Explicit Euler
(z_hat (1 - aT) + ...) diverges once aT = |x2| T / g(x2) > 2, i.e. above 0.28 mm/s on the lab rig.
"""

from __future__ import annotations

import math

from controller.lugre_params import LuGreParams


def observer_step(params: LuGreParams, z_hat: float, v: float, h: float, dt: float) -> float:
    """Eq. 11 over ``dt`` with x2 = v and h held: the exact (exponential) solution."""
    if dt <= 0.0:
        return z_hat
    a = abs(v) / params.g_m(v)
    at = a * dt
    if at < 1e-12:
        return z_hat + (v + h) * dt
    return z_hat * math.exp(-at) + (v + h) * (-math.expm1(-at)) / a


def observer_step_euler(params: LuGreParams, z_hat: float, v: float, h: float, dt: float) -> float:
    """Eq. 11 by explicit Euler, for comparison only: diverges when |v| dt / g(v) > 2."""
    return z_hat + dt * (v - abs(v) / params.g_m(v) * z_hat + h)
