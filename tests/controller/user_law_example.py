"""A user's own law, loaded with ``--law tests.controller.user_law_example:FeedForwardPI``.

It uses nothing but the documented interface of :mod:`controller.api`: ``from_config``,
``initial_state`` and ``step`` on frozen values. Position PI with a viscous feed-forward.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from controller.api import Command, Diagnostics, Measurement, PlantSpec, Reference


@dataclass(frozen=True)
class PiState:
    integral_N: float


class FeedForwardPI:
    name = "user-pi"

    def __init__(self, plant: PlantSpec, kp: float, ki: float) -> None:
        self.plant, self.kp, self.ki = plant, kp, ki

    @classmethod
    def from_config(cls, plant: PlantSpec, gains: Mapping[str, Any]) -> FeedForwardPI:
        return cls(plant, float(gains.get("kp", 5e7)), float(gains.get("ki", 2.5e7)))

    def initial_state(self, measurement: Measurement, reference: Reference) -> PiState:
        return PiState(0.0)

    def step(
        self, state: PiState, measurement: Measurement, reference: Reference
    ) -> tuple[PiState, Command]:
        e = reference.x_d_m - measurement.position_m
        integral = state.integral_N + self.ki * e * measurement.dt_s
        u = self.plant.viscous_N_s_per_m * reference.v_d_m_per_s + self.kp * e + integral
        thrust, sat = self.plant.clamp(u)
        if sat != "None":
            integral = state.integral_N  # freeze the integrator while saturated
        return PiState(integral), Command(
            thrust, Diagnostics(load_estimate_N=integral, saturation=sat)
        )
