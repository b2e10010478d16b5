"""The slave of an exported law FMU (pythonfmu): one of the project's laws behind FMI 2.0.

An FMU made by :func:`controller.fmu_export.export_law_fmu` holds a small generated module whose
class derives from :class:`LawSlave` and names the law, the datasheet text and the law's table.
The slave builds the law as the registry does (the built-in class with its datasheet table, or a
user's ``module:Class``) and, at each ``doStep(t, h)``, calls ``law.step`` on the inputs set for
t: the output after the step is the command of step t, the convention of
:class:`controller.fmu_law.FmuLaw`. Its variables are the default names of
:mod:`controller.fmu_model`, so an exported FMU runs as ``fmu:PATH.fmu`` with no ``[fmu]``
mapping. The velocity estimator and the trajectory stay outside, in the loop that drives it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any, ClassVar

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

from controller.api import ControlLaw, Measurement, Reference
from controller.config import RigConfig, parse_config
from controller.fmu_model import DIAGNOSTIC_ROLES, INPUT_ROLES, SATURATION_CODES, THRUST_ROLE
from controller.registry import BUILTIN, resolve
from protocol.errors import ConfigError


def law_table(spec: str, config: RigConfig, gains: Mapping[str, Any] | None) -> dict[str, Any]:
    """The table law ``spec`` is built with (``gains`` replaces the datasheet's)."""
    table = dict(gains) if gains is not None else config.law_table(spec)
    if spec in BUILTIN and not table:
        raise ConfigError(f"{config.source}: has no [laws.{spec}] table")
    return table


def make_law(spec: str, config: RigConfig, table: Mapping[str, Any]) -> ControlLaw[Any]:
    """Law ``spec`` on ``config`` with ``table`` (its ``velocity`` key is the loop's, left out),
    in this process (an FMU is sandboxed as a whole where it runs as a DUT).

    :raises ConfigError: unknown law, bad gains (the key named).
    """
    gains = {k: v for k, v in table.items() if k != "velocity"}
    try:
        law: ControlLaw[Any] = resolve(spec).from_config(config.plant_spec(), gains)
    except ConfigError as err:
        raise ConfigError(f"law {spec!r} on {config.source}: {err}") from err
    except (TypeError, ValueError, OverflowError) as err:
        raise ConfigError(f"law {spec!r} on {config.source}: bad gains: {err}") from err
    return law


class LawSlave(Fmi2Slave):
    """A law as a co-simulation slave; a generated subclass sets the three class attributes."""

    #: the law: a built-in name or ``module:Class``
    SPEC: ClassVar[str] = ""
    #: the controller datasheet's text and where it came from
    DATASHEET_TOML: ClassVar[str] = ""
    DATASHEET_SOURCE: ClassVar[str] = "<exported>"
    #: the law's table as JSON
    TABLE_JSON: ClassVar[str] = "{}"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        config = parse_config(self.DATASHEET_TOML, self.DATASHEET_SOURCE)
        self._law = make_law(self.SPEC, config, json.loads(self.TABLE_JSON))
        self._state: Any = None
        for role in INPUT_ROLES:
            setattr(self, role, 0.0)
            self.register_variable(
                Real(role, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous)
            )
        self.thrust_N = 0.0
        self.register_variable(Real(THRUST_ROLE, causality=Fmi2Causality.output))
        for role, kind in DIAGNOSTIC_ROLES.items():
            variable = {"real": Real, "integer": Integer, "boolean": Boolean}[kind]
            setattr(self, role, {"real": 0.0, "integer": 0, "boolean": False}[kind])
            variability = Fmi2Variability.continuous if kind == "real" else Fmi2Variability.discrete
            self.register_variable(
                variable(role, causality=Fmi2Causality.output, variability=variability)
            )

    def exit_initialization_mode(self) -> None:
        self._state = None  # a fresh law state at the first step

    def do_step(self, current_time: float, step_size: float) -> bool:
        m = Measurement(current_time, self.position_m, self.velocity_m_per_s, self.period_s)
        r = Reference(
            self.reference_position_m,
            self.reference_velocity_m_per_s,
            self.reference_acceleration_m_per_s2,
        )
        if self._state is None:
            self._state = self._law.initial_state(m, r)
        self._state, command = self._law.step(self._state, m, r)
        self.thrust_N = float(command.thrust_N)
        d = command.diagnostics
        for role, kind in DIAGNOSTIC_ROLES.items():
            value = getattr(d, role)
            if role == "saturation":
                value = SATURATION_CODES.index(value)
            elif kind == "boolean":
                value = bool(value)
            else:
                value = float(value)
            setattr(self, role, value)
        return True
