"""The parameters and the estimator state of the LuGre backstepping law (frozen dataclasses).

Gains are the *effective* ones in SI (:mod:`controller.paper` turns the paper's lambda_i into
them); g(v) of eq. 3 uses the nominal friction. :func:`check_box` is the one check of a box
[lo, hi] that every adaptive law's parameters use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.api import check_finite, check_nonnegative, check_positive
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
