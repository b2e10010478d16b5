"""Backstepping with the LuGre friction model: law eq. 10, observer eq. 11, adaptation eq. 16.

Conventions (the paper's, Table 1): tilde = estimate - true. With that convention the signs of
eq. 16 are right: for constant true values d(F_tilde)/dt = d(F_hat)/dt, so
    dF_hat/dt  = -g_F  e2,          dJ1_hat/dt = -g_J1 z_hat e2,
    dJ2_hat/dt = -g_J2 x2 e2,       h          = -g_z  e2,
with g_i > 0. The J1 law of eq. 16 prints z_tilde, which the controller cannot know (z is not
measured); the derivation of eq. 13 (whose hats must be tildes: F_hat - F = F_tilde, and
J1_hat z_hat - J1 z = J1_tilde z_hat + J1 z_tilde) shows the regressor is z_hat.

The gains here are the *effective* ones g_i in SI; :mod:`controller.paper` turns the paper's
lambda_i into them under a named reading (a table's ``reading`` key; docs/controller.md,
"readings of eq. 16"). ``lugre`` reads m and lambda as numbers on errors in mm and keeps only the
thrust bounds (``limits = false``); ``lugre-limited`` is the older lambda*m reading with boxes and
anti-windup.

Observer (eq. 11): dz_hat/dt = x2 - |x2|/g(x2) z_hat + h, with sigma0 g(v) = F_C + (F_S - F_C)
exp(-(v/v_s)^2). Over one period with x2 and h held, it is linear with constant coefficients and is
advanced *exactly*: z_hat(T) = z_hat e^{-aT} + (x2 + h)(1 - e^{-aT})/a, a = |x2|/g. Explicit Euler
(z_hat (1 - aT) + ...) diverges once aT = |x2| T / g(x2) > 2, i.e. above 0.28 mm/s on the lab rig.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import astuple, dataclass, replace
from typing import Any

from controller import backstepping as bs
from controller import paper
from controller.api import (
    Command,
    Diagnostics,
    Measurement,
    PlantSpec,
    Reference,
    check_finite,
    check_nonnegative,
    check_positive,
    params_from_table,
)
from controller.paper import TABLE2
from protocol.errors import ConfigError


@dataclass(frozen=True)
class LuGreParams:
    """Gains (effective, SI), the nominal friction of g(v), initial estimates and their boxes.

    Defaults are the paper's Table 2 (SI, lengths read as mm) except the adaptation gains, which
    depend on the mass: build them with :func:`controller.paper.adaptation_gains` or give
    ``lambda1``-``lambda4`` in a config table (:meth:`LuGreLaw.from_config`).

    :param k1_per_s: feedback gain k1 (also the corner of e2 = de1/dt + k1 e1).
    :param k2_per_s: feedback gain k2.
    :param gain_F_N_per_m: g_F of dF_hat/dt = -g_F e2 (N/s per m/s).
    :param gain_J1_N_per_m3: g_J1 of dJ1_hat/dt = -g_J1 z_hat e2.
    :param gain_J2_N_s2_per_m3: g_J2 of dJ2_hat/dt = -g_J2 x2 e2.
    :param gain_z: g_z of the observer injection h = -g_z e2 (dimensionless).
    :param sigma0_N_per_m: nominal bristle stiffness in g(v) (not adapted).
    :param coulomb_N: nominal F_C in g(v).
    :param stiction_N: nominal F_S in g(v).
    :param stribeck_m_per_s: nominal v_s in g(v).
    :param F0_N: initial F_hat.
    :param J10_N_per_m: initial J1_hat.
    :param J20_N_s_per_m: initial J2_hat (projected onto its box at the start).
    :param F_min_N: lower end of the box of F_hat (the load: >= 0).
    :param F_max_N: upper end (None: the upper thrust bound; a load above it cannot be pushed).
    :param J1_min_N_per_m: box of J1_hat.
    :param J2_min_N_s_per_m: box of J2_hat, intersected with the stability box below.
    :param stability_margin: rho of the box |J2_hat - m (k1+k2)| <= rho J2 (datasheet J2; 0: off).
    :param z_max_m: |z_hat| bound (0: 2 F_S / sigma0).
    :param freeze_on_saturation: cut the adaptation while the thrust is saturated and adapting
        would push it further out (anti-windup).
    :param feedback_mass_kg: the m of the feedback term m (a_d - k1 de1/dt - e1 - k2 e2) in SI
        (0: the plant's mass; the reading ``errors-in-mm`` puts m / 1e-3 here).
    :param limits: False: no box, no z_hat bound, no anti-windup: only the thrust bounds of
        Assumption 1 (the paper's law as printed). The box fields are then ignored.
    """

    k1_per_s: float = TABLE2["k1_per_s"]
    k2_per_s: float = TABLE2["k2_per_s"]
    gain_F_N_per_m: float = 0.0
    gain_J1_N_per_m3: float = 0.0
    gain_J2_N_s2_per_m3: float = 0.0
    gain_z: float = 0.0
    sigma0_N_per_m: float = TABLE2["sigma0_N_per_m"]
    coulomb_N: float = TABLE2["coulomb_N"]
    stiction_N: float = TABLE2["stiction_N"]
    stribeck_m_per_s: float = TABLE2["stribeck_m_per_s"]
    F0_N: float = TABLE2["F0_N"]
    J10_N_per_m: float = TABLE2["J10_N_per_m"]
    J20_N_s_per_m: float = TABLE2["J20_N_s_per_m"]
    F_min_N: float = 0.0
    F_max_N: float | None = None
    J1_min_N_per_m: float = 0.0
    J1_max_N_per_m: float = math.inf
    J2_min_N_s_per_m: float = 0.0
    J2_max_N_s_per_m: float = math.inf
    stability_margin: float = 0.5
    z_max_m: float = 0.0
    freeze_on_saturation: bool = True
    feedback_mass_kg: float = 0.0
    limits: bool = True

    def __post_init__(self) -> None:
        for name in (
            "k1_per_s",
            "k2_per_s",
            "sigma0_N_per_m",
            "coulomb_N",
            "stiction_N",
            "stribeck_m_per_s",
        ):
            check_positive(name, getattr(self, name))
        for name in (
            "gain_F_N_per_m",
            "gain_J1_N_per_m3",
            "gain_J2_N_s2_per_m3",
            "gain_z",
            "z_max_m",
            "stability_margin",
            "feedback_mass_kg",
        ):
            check_nonnegative(name, getattr(self, name))
        for name in ("F0_N", "J10_N_per_m", "J20_N_s_per_m"):
            check_finite(name, getattr(self, name))
        if self.stiction_N < self.coulomb_N:
            raise ConfigError(
                f"stiction_N = {self.stiction_N!r} must not be below coulomb_N = {self.coulomb_N!r}"
            )
        boxes = (
            ("F_min_N", "F_max_N"),
            ("J1_min_N_per_m", "J1_max_N_per_m"),
            ("J2_min_N_s_per_m", "J2_max_N_s_per_m"),
        )
        for lo, hi in boxes:
            check_box(lo, getattr(self, lo), hi, getattr(self, hi))
        for flag in ("freeze_on_saturation", "limits"):
            if not isinstance(getattr(self, flag), bool):
                raise ConfigError(f"{flag}: expected true or false, got {getattr(self, flag)!r}")

    def g_m(self, v: float) -> float:
        """g(v) of eq. 3 with the nominal parameters (metres of bristle deflection)."""
        x = v / self.stribeck_m_per_s
        return (self.coulomb_N + (self.stiction_N - self.coulomb_N) * math.exp(-x * x)) / (
            self.sigma0_N_per_m
        )

    @property
    def z_bound_m(self) -> float:
        if not self.limits:
            return math.inf
        return self.z_max_m if self.z_max_m > 0.0 else 2.0 * self.stiction_N / self.sigma0_N_per_m


def check_box(lo_name: str, lo: float, hi_name: str, hi: float | None) -> None:
    """:class:`ConfigError` unless [lo, hi] is a non-empty box (infinite ends allowed)."""
    for key, value in ((lo_name, lo), (hi_name, hi)):
        if value is None and key == hi_name:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
    if lo == math.inf or hi == -math.inf:
        raise ConfigError(f"{lo_name}/{hi_name}: the box [{lo!r}, {hi!r}] is empty")
    if hi is not None and lo > hi:
        raise ConfigError(
            f"{lo_name} = {lo!r} must not exceed {hi_name} = {hi!r} (inverted bounds)"
        )


@dataclass(frozen=True)
class LuGreState:
    """F_hat, J1_hat, J2_hat and the observer's z_hat."""

    F_hat_N: float
    J1_hat_N_per_m: float
    J2_hat_N_s_per_m: float
    z_hat_m: float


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


def pop_reading(out: dict[str, Any], what: str) -> str:
    """The ``reading`` key of a law table (default ``lambda-m-mm``), removed from ``out``."""
    reading = out.pop("reading", "lambda-m-mm")
    if reading not in paper.READINGS:
        raise ConfigError(
            f"{what}: reading = {reading!r} is not one of {', '.join(paper.READINGS)}"
        )
    return str(reading)


def paper_table(table: Mapping[str, Any], mass_kg: float, what: str) -> dict[str, Any]:
    """A config table with the paper's ``lambda1``-``lambda4`` turned into effective gains under
    the table's ``reading`` (:func:`controller.paper.reading_gains`)."""
    out = dict(table)
    reading = pop_reading(out, what)
    lambdas = [k for k in ("lambda1", "lambda2", "lambda3", "lambda4") if k in out]
    if not lambdas:
        return out
    if len(lambdas) != 4:
        missing = sorted({"lambda1", "lambda2", "lambda3", "lambda4"} - set(lambdas))
        raise ConfigError(f"{what}: give all of lambda1-lambda4 or none (missing {missing})")
    clash = sorted(k for k in out if k.startswith("gain_") or k == "feedback_mass_kg")
    if clash:
        raise ConfigError(f"{what}: give either lambda1-lambda4 or {clash[0]}, not both")
    values = [
        check_nonnegative(k, out.pop(k)) for k in ("lambda1", "lambda2", "lambda3", "lambda4")
    ]
    (g_f, g_j1, g_j2), g_z, m_fb = paper.reading_gains(
        reading, mass_kg, tuple(values[:3]), values[3]
    )
    out.update(
        gain_F_N_per_m=g_f,
        gain_J1_N_per_m3=g_j1,
        gain_J2_N_s2_per_m3=g_j2,
        gain_z=g_z,
        feedback_mass_kg=m_fb,
    )
    return out


def datasheet_table(table: Mapping[str, Any], plant: PlantSpec, what: str) -> dict[str, Any]:
    """Resolve the two switches that take values from the controller's datasheet of the rig.

    ``datasheet = true``: the nominal friction of g(v) (sigma0, F_C, F_S, v_s) and J1_hat(0) =
    sigma0 come from the datasheet. ``viscous_match = true``: k2 is chosen so that
    m (k1 + k2) = J2 (datasheet) and J2_hat(0) = J2: the velocity feedback of the backstepping
    term then cancels the viscous compensation J2_hat x2, so the (quantised) velocity estimate
    drops out of the thrust (docs/controller.md, "tuned configuration").
    """
    out = dict(table)
    if out.pop("datasheet", False) is True:
        if not plant.has_friction_datasheet:
            raise ConfigError(f"{what}: datasheet = true needs sigma0, F_C, F_S and v_s in [plant]")
        for key in ("sigma0_N_per_m", "coulomb_N", "stiction_N", "stribeck_m_per_s", "J10_N_per_m"):
            if key in out:
                raise ConfigError(f"{what}: {key} is set by datasheet = true; remove one of them")
        out.update(
            sigma0_N_per_m=plant.sigma0_N_per_m,
            coulomb_N=plant.coulomb_N,
            stiction_N=plant.stiction_N,
            stribeck_m_per_s=plant.stribeck_m_per_s,
            J10_N_per_m=plant.sigma0_N_per_m,
        )
    if out.pop("viscous_match", False) is True:
        if plant.viscous_N_s_per_m <= 0.0:
            raise ConfigError(f"{what}: viscous_match = true needs viscous_N_s_per_m in [plant]")
        for key in ("k2_per_s", "J20_N_s_per_m"):
            if key in out:
                raise ConfigError(f"{what}: {key} is set by viscous_match = true; remove one")
        k1 = check_positive("k1_per_s", out.get("k1_per_s", TABLE2["k1_per_s"]))
        k2 = plant.viscous_N_s_per_m / plant.mass_kg - k1
        if k2 <= 0.0:
            raise ConfigError(
                f"{what}: viscous_match needs J2/m = {plant.viscous_N_s_per_m / plant.mass_kg:g} "
                f"1/s above k1 = {k1:g} 1/s"
            )
        out.update(k2_per_s=k2, J20_N_s_per_m=plant.viscous_N_s_per_m)
    for key in ("datasheet", "viscous_match"):
        if key in table and not isinstance(table[key], bool):
            raise ConfigError(f"{what}: {key} must be true or false, got {table[key]!r}")
    return out


class LuGreLaw:
    """Eq. 10 + eq. 11 + eq. 16 (tilde = estimate - true); projection and anti-windup unless
    ``params.limits`` is False (``lugre``: the paper's law with the thrust bounds only).

    :param plant: mass, thrust bounds and datasheet J2 (the controller's view of the rig).
    :param params: gains, nominal friction, initial estimates and boxes.
    :raises ConfigError: a box that is empty once intersected with the stability box.
    """

    name = "lugre"

    def __init__(self, plant: PlantSpec, params: LuGreParams | None = None) -> None:
        self.plant = plant
        p = params or LuGreParams()
        f_max = plant.thrust_max_N if p.F_max_N is None else p.F_max_N
        check_box("F_min_N", p.F_min_N, "F_max_N", f_max)
        margin = p.stability_margin if p.limits else 0.0
        s_lo, s_hi = bs.stable_viscous_box(plant, p.k1_per_s, p.k2_per_s, margin)
        j2 = (max(p.J2_min_N_s_per_m, s_lo), min(p.J2_max_N_s_per_m, s_hi))
        if j2[0] > j2[1]:
            raise ConfigError(
                f"J2 box [{p.J2_min_N_s_per_m!r}, {p.J2_max_N_s_per_m!r}] N*s/m lies outside the "
                f"stable box [{s_lo:.6g}, {s_hi:.6g}] = m(k1+k2) -+ {p.stability_margin} * "
                f"{plant.viscous_N_s_per_m:g} N*s/m"
            )
        self.params = p
        self.box_F = (p.F_min_N, f_max)
        self.box_J1 = (p.J1_min_N_per_m, p.J1_max_N_per_m)
        self.box_J2 = j2
        if not p.limits:
            self.box_F = self.box_J1 = self.box_J2 = (-math.inf, math.inf)
        self.feedback_mass_kg = p.feedback_mass_kg or plant.mass_kg

    @classmethod
    def from_config(cls, plant: PlantSpec, gains: Mapping[str, Any]) -> LuGreLaw:
        """The law from a config table: :class:`LuGreParams` fields, or the paper's
        ``lambda1``-``lambda4`` instead of the ``gain_*`` fields, and the switches ``datasheet`` and
        ``viscous_match`` (:func:`datasheet_table`)."""
        table = paper_table(datasheet_table(gains, plant, cls.name), plant.mass_kg, cls.name)
        return cls(plant, LuGreParams(**params_from_table(LuGreParams, table, cls.name)))

    def initial_state(self, measurement: Measurement, reference: Reference) -> LuGreState:
        p = self.params
        return LuGreState(
            bs.clip(p.F0_N, *self.box_F),
            bs.clip(p.J10_N_per_m, *self.box_J1),
            bs.clip(p.J20_N_s_per_m, *self.box_J2),
            0.0,
        )

    def _advance(
        self, state: LuGreState, v: float, e2: float, dt: float, adapt: bool
    ) -> LuGreState:
        p = self.params
        h = -p.gain_z * e2 if adapt else 0.0
        zb = p.z_bound_m
        z = observer_step(p, state.z_hat_m, v, h, dt)
        z = bs.clip(z, -zb, zb) if math.isfinite(zb) else z
        if not adapt or dt <= 0.0:
            return replace(state, z_hat_m=z)
        return LuGreState(
            bs.clip(state.F_hat_N - p.gain_F_N_per_m * e2 * dt, *self.box_F),
            bs.clip(state.J1_hat_N_per_m - p.gain_J1_N_per_m3 * z * e2 * dt, *self.box_J1),
            bs.clip(state.J2_hat_N_s_per_m - p.gain_J2_N_s2_per_m3 * v * e2 * dt, *self.box_J2),
            z,
        )

    @staticmethod
    def _thrust(s: LuGreState, v: float, fb: float) -> float:
        return fb + s.F_hat_N + s.J1_hat_N_per_m * s.z_hat_m + s.J2_hat_N_s_per_m * v

    def step(
        self, state: LuGreState, measurement: Measurement, reference: Reference
    ) -> tuple[LuGreState, Command]:
        p = self.params
        v, dt = measurement.velocity_m_per_s, measurement.dt_s
        err = bs.errors(p.k1_per_s, measurement, reference)
        fb = bs.feedback_N(self.feedback_mass_kg, p.k1_per_s, p.k2_per_s, err, reference)
        new = self._advance(state, v, err.e2_m_per_s, dt, adapt=True)
        u_raw = self._thrust(new, v, fb)
        held = False
        if p.limits and p.freeze_on_saturation and dt > 0.0:
            hold = self._advance(state, v, err.e2_m_per_s, dt, adapt=False)
            alpha = bs.admissible_fraction(self.plant, u_raw, self._thrust(hold, v, fb))
            if alpha < 1.0:
                new = LuGreState(
                    *(h + alpha * (a - h) for a, h in zip(astuple(new), astuple(hold), strict=True))
                )
                u_raw, held = self._thrust(new, v, fb), True
        u, sat = bs.bounded(self.plant, u_raw)
        diag = Diagnostics(
            speed_error_m_per_s=err.e2_m_per_s,
            load_estimate_N=new.F_hat_N,
            friction_estimate_N=new.J1_hat_N_per_m * new.z_hat_m + new.J2_hat_N_s_per_m * v,
            bristle_estimate_m=new.z_hat_m,
            j1_estimate_N_per_m=new.J1_hat_N_per_m,
            j2_estimate_N_s_per_m=new.J2_hat_N_s_per_m,
            saturation=sat,
            adaptation_frozen=held,
        )
        return new, Command(u, diag)
