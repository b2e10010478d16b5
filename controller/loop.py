"""One control step, pure: trajectory + velocity estimate + law + force-to-pressure conversion.

:class:`ControlLoop` is what both the CAN node and the closed-loop tests run, so that a test on
the in-process plant exercises exactly the code the node executes. No clock, no I/O: time is the
bench's step time t_k passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from controller import trajectory as traj
from controller.api import Command, ControlLaw, Measurement, PlantSpec, Reference, Saturation
from controller.estimators import VelocityEstimator
from protocol.errors import ConfigError, SafetyError

#: A thrust beyond this many times the upper bound of Assumption 1 is not a saturating command
#: but a law whose numerics broke down: a fault, not a clamp.
THRUST_SANITY_FACTOR = 1000.0


@dataclass(frozen=True)
class LoopState:
    """Everything that carries over between steps."""

    trajectory: traj.TrajectoryState
    t_s: float | None = None  # time of the last step (None before the first)
    law: Any = None
    estimator: Any = None


@dataclass(frozen=True)
class StepOutput:
    """One step's result: what the law saw and said, and the valve set-point."""

    measurement: Measurement
    reference: Reference
    command: Command
    thrust_N: float  # inside Assumption 1's bounds
    pressure_Pa: float  # thrust_N / thrust area: the set-point of the thrust relief valve
    saturation: Saturation


class ControlLoop:
    """A law with its velocity estimator and trajectory generator.

    :param law: the control law (built-in or user).
    :param estimator: the velocity estimator.
    :param plant: bounds and period (the law's own copy may differ for a user law: the loop
        clamps to these bounds whatever the law returns).
    :param thrust_area_m2: piston area times driven cylinders (u = p * area).
    :param trajectory: smoothing of speed changes.
    """

    def __init__(
        self,
        law: ControlLaw[Any],
        estimator: VelocityEstimator,
        plant: PlantSpec,
        thrust_area_m2: float,
        trajectory: traj.TrajectoryParams | None = None,
    ) -> None:
        if not (thrust_area_m2 > 0.0 and math.isfinite(thrust_area_m2)):
            raise ConfigError(f"thrust_area_m2: {thrust_area_m2!r} must be a positive number")
        self.law = law
        self.estimator = estimator
        self.plant = plant
        self.thrust_area_m2 = float(thrust_area_m2)
        self.trajectory = trajectory or traj.TrajectoryParams()

    def start(self, t_s: float, start_position_m: float, speed_m_per_s: float) -> LoopState:
        """A run from ``t_s``: x_d(t_s) = ``start_position_m`` at ``speed_m_per_s``."""
        return LoopState(traj.start(t_s, start_position_m, speed_m_per_s))

    def set_speed(self, state: LoopState, t_s: float, speed_m_per_s: float) -> LoopState:
        """The operator asked for ``speed_m_per_s`` from ``t_s`` on (smoothed)."""
        trajectory = traj.change_speed(self.trajectory, state.trajectory, t_s, speed_m_per_s)
        if trajectory is state.trajectory:
            return state  # the same speed: nothing changes (the state is frozen)
        return replace(state, trajectory=trajectory)

    def step(self, state: LoopState, t_s: float, position_m: float) -> tuple[LoopState, StepOutput]:
        """The command for the sample ``position_m`` taken at ``t_s``.

        :raises SafetyError: the law returned a thrust that is not a finite number.
        """
        if state.t_s is None:
            est_state = self.estimator.initial_state(position_m)
            velocity, dt = 0.0, 0.0
        else:
            dt = t_s - state.t_s
            est_state, velocity = self.estimator.step(state.estimator, position_m, dt)
        reference = traj.evaluate(state.trajectory, t_s)
        measurement = Measurement(t_s, position_m, velocity, dt)
        law_state = state.law
        if state.t_s is None:
            law_state = self.law.initial_state(measurement, reference)
        law_state, command = self.law.step(law_state, measurement, reference)
        if not isinstance(command, Command):
            raise SafetyError(
                f"law {getattr(self.law, 'name', self.law)!r} returned "
                f"{type(command).__name__} at t = {t_s:.3f} s; expected a Command"
            )
        thrust = command.thrust_N
        limit = THRUST_SANITY_FACTOR * self.plant.thrust_max_N
        if (
            isinstance(thrust, bool)
            or not isinstance(thrust, int | float)
            or not abs(thrust) <= limit
        ):  # also NaN, inf and integers beyond any float
            raise SafetyError(
                f"law {getattr(self.law, 'name', self.law)!r} returned thrust "
                f"{str(thrust)[:40]} N at t = {t_s:.3f} s; expected a finite "
                f"number within {THRUST_SANITY_FACTOR:g} x the upper bound "
                f"({limit:.4g} N)"
            )
        bounded, sat = self.plant.clamp(float(thrust))
        out = StepOutput(
            measurement, reference, command, bounded, bounded / self.thrust_area_m2, sat
        )
        return LoopState(state.trajectory, t_s, law_state, est_state), out
