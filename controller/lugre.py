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

The observer of eq. 11 is advanced exactly over a period (:mod:`controller.lugre_observer`); the
parameters and state are :mod:`controller.lugre_params`; a config table becomes parameters in
:mod:`controller.law_tables`. This module is the law itself.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import astuple, replace
from typing import Any

from controller import backstepping as bs
from controller.api import (
    Command,
    Diagnostics,
    Measurement,
    PlantSpec,
    Reference,
    params_from_table,
)
from controller.law_tables import datasheet_table, estimates_table, paper_table, pop_reading
from controller.lugre_observer import observer_step, observer_step_euler
from controller.lugre_params import LuGreParams, LuGreState, check_box

__all__ = [
    "LuGreLaw",
    "LuGreParams",
    "LuGreState",
    "check_box",
    "datasheet_table",
    "observer_step",
    "observer_step_euler",
    "paper_table",
    "pop_reading",
]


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
        j2 = bs.viscous_box(
            plant, "J2", (p.J2_min_N_s_per_m, p.J2_max_N_s_per_m), p.k1_per_s, p.k2_per_s, margin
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
        ``lambda1``-``lambda4`` instead of the ``gain_*`` fields, the ``estimates`` reading
        (:func:`estimates_table`) and the switches ``datasheet`` and ``viscous_match``
        (:func:`datasheet_table`)."""
        table = estimates_table(gains, plant, cls.name, "lugre")
        table = paper_table(datasheet_table(table, plant, cls.name), plant.mass_kg, cls.name)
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
