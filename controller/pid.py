"""What a site uses today: position PI(D) with speed feed-forward and anti-windup.

    e = x_1d - x (positive when the machine lags behind)
    u = u_bias + K_ff v_d + K_p e + K_i I + K_d (v_d - x2),      dI/dt = e

The integrator is conditional (anti-windup): an integration step that would push the unbounded
thrust further beyond a bound is cut to the part that reaches the bound, as in the backstepping
laws.
The derivative acts on the velocity estimate (no derivative kick on a set-point change).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from controller import backstepping as bs
from controller.api import (
    Command,
    Diagnostics,
    Measurement,
    PlantSpec,
    Reference,
    check_finite,
    check_nonnegative,
    params_from_table,
)


@dataclass(frozen=True)
class PidParams:
    """Gains in SI.

    :param kp_N_per_m: proportional gain on the position error.
    :param ki_N_per_m_s: integral gain.
    :param kd_N_s_per_m: derivative gain (on de/dt = v_d - x2).
    :param kff_N_s_per_m: speed feed-forward, thrust per unit of desired speed.
    :param bias_N: constant thrust offset (a site's "base pressure").
    :param integral0_N: initial integral term K_i I (bumpless start at a known load).
    """

    kp_N_per_m: float = 1.0e8
    ki_N_per_m_s: float = 2.0e7
    kd_N_s_per_m: float = 0.0
    kff_N_s_per_m: float = 0.0
    bias_N: float = 0.0
    integral0_N: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp_N_per_m", "ki_N_per_m_s", "kd_N_s_per_m", "kff_N_s_per_m"):
            check_nonnegative(name, getattr(self, name))
        check_finite("bias_N", self.bias_N)
        check_finite("integral0_N", self.integral0_N)


@dataclass(frozen=True)
class PidState:
    """The integral term K_i I (kept in newtons so that K_i changes stay bumpless)."""

    integral_N: float


class PidLaw:
    """Position PI(D) + speed feed-forward with conditional integration."""

    name = "pid"

    def __init__(self, plant: PlantSpec, params: PidParams | None = None) -> None:
        self.plant = plant
        self.params = params or PidParams()

    @classmethod
    def from_config(cls, plant: PlantSpec, gains: Mapping[str, Any]) -> PidLaw:
        return cls(plant, PidParams(**params_from_table(PidParams, gains, cls.name)))

    def initial_state(self, measurement: Measurement, reference: Reference) -> PidState:
        return PidState(self.params.integral0_N)

    def step(
        self, state: PidState, measurement: Measurement, reference: Reference
    ) -> tuple[PidState, Command]:
        p = self.params
        e = reference.x_d_m - measurement.position_m
        e_dot = reference.v_d_m_per_s - measurement.velocity_m_per_s
        ff = p.bias_N + p.kff_N_s_per_m * reference.v_d_m_per_s
        fixed = ff + p.kp_N_per_m * e + p.kd_N_s_per_m * e_dot
        integral = state.integral_N + p.ki_N_per_m_s * e * measurement.dt_s
        u_raw = fixed + integral
        held = False
        if measurement.dt_s > 0.0:
            alpha = bs.admissible_fraction(self.plant, u_raw, fixed + state.integral_N)
            if alpha < 1.0:
                integral = state.integral_N + alpha * (integral - state.integral_N)
                u_raw, held = fixed + integral, True
        u, sat = bs.bounded(self.plant, u_raw)
        diag = Diagnostics(
            speed_error_m_per_s=-e_dot,
            load_estimate_N=integral,
            friction_estimate_N=ff,
            saturation=sat,
            adaptation_frozen=held,
        )
        return PidState(integral), Command(u, diag)
