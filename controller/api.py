"""The documented interface of a control law: what goes in, what comes out, nothing else.

A control law is a pure step function on frozen values: no clock, no I/O, no bus. The node
(:mod:`controller.node`) measures, estimates the velocity and generates the desired trajectory;
the law only maps ``(state, measurement, reference)`` to ``(new state, command)``.

Every built-in law (``lugre``, ``baseline``, ``pid``) implements exactly this interface, and so
must a user's own law loaded with ``--law module:Class``::

    class MyLaw:
        name = "my-law"

        @classmethod
        def from_config(cls, plant: PlantSpec, gains: Mapping[str, Any]) -> MyLaw: ...

        def initial_state(self, measurement: Measurement, reference: Reference) -> MyState: ...

        def step(self, state: MyState, measurement: Measurement,
                 reference: Reference) -> tuple[MyState, Command]: ...

``from_config`` receives the controller's datasheet view of the rig (:class:`PlantSpec`: mass,
thrust bounds, period) and the table ``[laws.<name>]`` of the controller config (empty for a user
law unless ``--gains`` names one). The state may be any value; frozen dataclasses are advised.
Units are SI throughout (m, s, N, kg).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Literal, Protocol, TypeVar, runtime_checkable

from protocol.errors import ConfigError

Saturation = Literal["None", "Lower", "Upper"]


def check_finite(name: str, value: float) -> float:
    """``value`` as float, or :class:`ConfigError` naming ``name`` if it is not a finite number."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def check_positive(name: str, value: float) -> float:
    """``value`` if it is a finite number > 0, else :class:`ConfigError`."""
    v = check_finite(name, value)
    if v <= 0.0:
        raise ConfigError(f"{name}: {v!r} must be > 0")
    return v


def check_nonnegative(name: str, value: float) -> float:
    """``value`` if it is a finite number >= 0, else :class:`ConfigError`."""
    v = check_finite(name, value)
    if v < 0.0:
        raise ConfigError(f"{name}: {v!r} must be >= 0")
    return v


def check_bounds(lo_name: str, lo: float, hi_name: str, hi: float) -> None:
    """:class:`ConfigError` unless ``lo <= hi`` (both finite)."""
    a, b = check_finite(lo_name, lo), check_finite(hi_name, hi)
    if a > b:
        raise ConfigError(f"{lo_name} = {a!r} must not exceed {hi_name} = {b!r} (inverted bounds)")


@dataclass(frozen=True)
class PlantSpec:
    """What a law may know of the plant: the controller's datasheet view, never the emulator's.

    :param mass_kg: moving mass (the paper assumes it known, section 3.3).
    :param thrust_min_N: lower thrust bound of Assumption 1 (0: no pressure).
    :param thrust_max_N: upper thrust bound of Assumption 1.
    :param period_s: control period T.
    :param encoder_resolution_m: position quantum of the encoder.
    :param viscous_N_s_per_m: datasheet value of the viscous coefficient J2 = sigma1 + sigma2
        (0: unknown). The sampled loop is stable only while |J2_hat - m (k1 + k2)| < J2; laws use
        it to box their viscous estimate (docs/controller.md, "discrete-time bound").
    :param sigma0_N_per_m: datasheet bristle stiffness (0: unknown).
    :param coulomb_N: datasheet Coulomb friction F_C (0: unknown).
    :param stiction_N: datasheet stiction F_S (0: unknown).
    :param stribeck_m_per_s: datasheet Stribeck velocity v_s (0: unknown).
    :param load_N: the nominal load the plant works against, F of eq. 1 (0: unknown): on the lab
        rig the setting of the load-simulation cylinders.
    """

    mass_kg: float
    thrust_min_N: float
    thrust_max_N: float
    period_s: float
    encoder_resolution_m: float = 5e-6
    viscous_N_s_per_m: float = 0.0
    sigma0_N_per_m: float = 0.0
    coulomb_N: float = 0.0
    stiction_N: float = 0.0
    stribeck_m_per_s: float = 0.0
    load_N: float = 0.0

    def __post_init__(self) -> None:
        check_positive("mass_kg", self.mass_kg)
        check_nonnegative("thrust_min_N", self.thrust_min_N)
        check_positive("thrust_max_N", self.thrust_max_N)
        check_bounds("thrust_min_N", self.thrust_min_N, "thrust_max_N", self.thrust_max_N)
        check_positive("period_s", self.period_s)
        check_positive("encoder_resolution_m", self.encoder_resolution_m)
        for name in (
            "viscous_N_s_per_m",
            "sigma0_N_per_m",
            "coulomb_N",
            "stiction_N",
            "stribeck_m_per_s",
            "load_N",
        ):
            check_nonnegative(name, getattr(self, name))

    @property
    def has_friction_datasheet(self) -> bool:
        """True when the LuGre datasheet values (sigma0, F_C, F_S, v_s) are all known."""
        return (
            min(self.sigma0_N_per_m, self.coulomb_N, self.stiction_N, self.stribeck_m_per_s) > 0.0
        )

    def clamp(self, thrust_N: float) -> tuple[float, Saturation]:
        """``thrust_N`` inside the bounds of Assumption 1, and which bound (if any) was hit."""
        if thrust_N >= self.thrust_max_N:
            return self.thrust_max_N, "Upper"
        if thrust_N <= self.thrust_min_N:
            return self.thrust_min_N, "Lower"
        return thrust_N, "None"


@dataclass(frozen=True)
class Measurement:
    """What the law sees at step k.

    :param t_s: time of the sample, t_k = k*T, from the bench's clock (not the wall clock).
    :param position_m: encoder position x_k (quantised by the encoder).
    :param velocity_m_per_s: velocity estimate at t_k from the selected estimator.
    :param dt_s: time since the previous step (T in a regular run; 0 at the first step).
    """

    t_s: float
    position_m: float
    velocity_m_per_s: float
    dt_s: float


@dataclass(frozen=True)
class Reference:
    """The desired trajectory at t_k: x_1d and its first two derivatives."""

    x_d_m: float
    v_d_m_per_s: float
    a_d_m_per_s2: float = 0.0


@dataclass(frozen=True)
class Diagnostics:
    """What a law reports beside its command (sent as ControllerDiag; law-specific meaning).

    :param speed_error_m_per_s: e2 (backstepping laws: x2 - x2d) or de1/dt (pid).
    :param load_estimate_N: F_hat (lugre), F2_hat (baseline), the integral term (pid).
    :param friction_estimate_N: the friction the law compensates (J1_hat z_hat + J2_hat v for
        lugre, b_hat v for baseline, the speed feed-forward for pid).
    :param bristle_estimate_m: z_hat of the bristle observer (lugre only).
    :param j1_estimate_N_per_m: J1_hat (lugre only).
    :param j2_estimate_N_s_per_m: J2_hat (lugre) or b_hat (baseline).
    :param saturation: which thrust bound the command was clamped to.
    :param adaptation_frozen: the adaptation (or integrator) was held this step.
    """

    speed_error_m_per_s: float = 0.0
    load_estimate_N: float = 0.0
    friction_estimate_N: float = 0.0
    bristle_estimate_m: float = 0.0
    j1_estimate_N_per_m: float = 0.0
    j2_estimate_N_s_per_m: float = 0.0
    saturation: Saturation = "None"
    adaptation_frozen: bool = False


@dataclass(frozen=True)
class Command:
    """The law's output for step k: the thrust force (inside the bounds) and diagnostics."""

    thrust_N: float
    diagnostics: Diagnostics = Diagnostics()


def params_from_table(cls: type[Any], table: Mapping[str, Any], what: str) -> dict[str, Any]:
    """Keyword arguments for dataclass ``cls`` from a config table; an unknown key is an error."""
    valid = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - valid)
    if unknown:
        raise ConfigError(
            f"{what}: unknown parameter {unknown[0]!r}; valid: {', '.join(sorted(valid))}"
        )
    return dict(table)


StateT = TypeVar("StateT")


@runtime_checkable
class ControlLaw(Protocol[StateT]):
    """A control law: a pure function of (state, measurement, reference)."""

    name: str

    def initial_state(self, measurement: Measurement, reference: Reference) -> StateT:
        """The law's state before its first step (at the first measurement of a run)."""
        ...

    def step(
        self, state: StateT, measurement: Measurement, reference: Reference
    ) -> tuple[StateT, Command]:
        """The command for this step and the state for the next one."""
        ...


class LawFactory(Protocol):
    """How a law class is built from the controller config (see the module docstring)."""

    def from_config(self, plant: PlantSpec, gains: Mapping[str, Any]) -> ControlLaw[Any]: ...
