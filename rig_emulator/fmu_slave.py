"""The slave of an exported rig FMU (pythonfmu): the emulated plant, valves and sensors.

An FMU made by :func:`rig_emulator.fmu_export.export_rig_fmu` holds a generated module whose
class derives from :class:`RigSlave` and carries the rig file's text. Each ``doStep(t, h)`` holds
the inputs for h (the valve set-points of one period, as the rig node does between two BenchSync)
and integrates the plant with the emulator's own ``advance``; the outputs are the sensors sampled
at t + h. Variables (SI)::

    inputs      thrust_pressure_setpoint_Pa  the thrust relief valve's set-point (ThrustCmd's
                                             ThrustPressure); the thrust is p x piston area x
                                             cylinders in group_mask
                load_force_N                 the demanded load (LoadCmd's LoadForce)
                group_mask                   the driven thrust groups (Integer; all by default)
    parameters  start_position_m             where the plant starts at rest (the rig's default)
                seed                         seed of the gauge noise (a rig with noise only)
    outputs     encoder_count, encoder_position_m   the encoder (counts, and counts x resolution)
                thrust_pressure_Pa, load_pressure_Pa  the gauges' readings
                position_m, velocity_m_per_s        the plant's true position and speed
                end_stop_retracted, end_stop_extended  the end-stop switches

It is the plant, not the rig's CAN node: no watchdog, no SafeStop, no fault injection, no
command latency. An input that is not a finite number, or a group mask outside the rig's groups,
fails the step (``fmi2DoStep`` returns ``fmi2Discard``) with a logged message naming it.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from rig_emulator.params import RigParams, parse_rig
from rig_emulator.plant import PlantState, advance, initial_state
from rig_emulator.sensors import sample

_OUTPUTS_REAL = (
    "encoder_position_m",
    "thrust_pressure_Pa",
    "load_pressure_Pa",
    "position_m",
    "velocity_m_per_s",
)


class RigSlave(Fmi2Slave):
    """The rig's plant as a co-simulation slave; a generated subclass sets the rig's text."""

    RIG_TOML: ClassVar[str] = ""
    RIG_SOURCE: ClassVar[str] = "<exported>"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.params: RigParams = parse_rig(self.RIG_TOML, self.RIG_SOURCE)
        p = self.params
        self.thrust_pressure_setpoint_Pa = 0.0
        self.load_force_N = 0.0
        self.group_mask = p.all_groups_mask
        self.start_position_m = p.start_position_m
        self.seed = 0
        for name in ("thrust_pressure_setpoint_Pa", "load_force_N"):
            self.register_variable(
                Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous)
            )
        self.register_variable(
            Integer(
                "group_mask", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete
            )
        )
        self.register_variable(
            Real("start_position_m", causality=Fmi2Causality.parameter,
                 variability=Fmi2Variability.fixed)
        )  # fmt: skip
        self.register_variable(
            Integer("seed", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        )
        self.encoder_count = 0
        discrete = Fmi2Variability.discrete
        self.register_variable(
            Integer("encoder_count", causality=Fmi2Causality.output, variability=discrete)
        )
        for name in _OUTPUTS_REAL:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        self.end_stop_retracted = False
        self.end_stop_extended = False
        for name in ("end_stop_retracted", "end_stop_extended"):
            self.register_variable(
                Boolean(name, causality=Fmi2Causality.output, variability=discrete)
            )
        self.plant: PlantState | None = None
        self.rng: np.random.Generator | None = None

    def exit_initialization_mode(self) -> None:
        self.plant = initial_state(self.params, float(self.start_position_m))
        self.rng = np.random.default_rng(int(self.seed))
        self._sample()

    def _sample(self) -> None:
        assert self.plant is not None
        r = sample(self.params, self.plant, rng=self.rng)
        self.encoder_count = r.encoder_count
        self.encoder_position_m = r.encoder_position_m(self.params)
        self.thrust_pressure_Pa = r.thrust_pressure_Pa
        self.load_pressure_Pa = r.load_pressure_Pa
        self.position_m = self.plant.position_m
        self.velocity_m_per_s = self.plant.velocity_m_per_s
        self.end_stop_retracted = r.end_stop_retracted
        self.end_stop_extended = r.end_stop_extended

    def _refuse(self, why: str) -> bool:
        self.log(why, Fmi2Status.error)
        return False

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.plant is None:
            return self._refuse("doStep before the initialisation")
        for name in ("thrust_pressure_setpoint_Pa", "load_force_N"):
            value = getattr(self, name)
            if not math.isfinite(value):
                return self._refuse(f"input {name} is {value!r} at t = {current_time:g} s")
        mask = int(self.group_mask)
        groups = len(self.params.cylinder_groups)
        if not 1 <= mask < 1 << groups:
            return self._refuse(
                f"input group_mask is {mask} at t = {current_time:g} s; "
                f"valid: 1..{(1 << groups) - 1}"
            )
        self.plant = advance(
            self.params,
            self.plant,
            thrust_pressure_setpoint_Pa=self.thrust_pressure_setpoint_Pa,
            load_force_N=self.load_force_N,
            group_mask=mask,
            dt_s=step_size,
        )
        self._sample()
        return True
