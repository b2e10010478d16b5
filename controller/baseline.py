"""Backstepping without the LuGre model (section 3.2, eq. 19-20), adaptive F2 and b.

    u2 = m (d2x1d/dt2 - k1 de1/dt - e1 - k2 e2) + F2_hat + b_hat x2
    dF2_hat/dt = -g_F2 e2,     db_hat/dt = -g_b x2 e2

F2 lumps the earth pressure and the friction; b is the viscous coefficient. The signs follow the
paper's convention (tilde = estimate - true). The paper's lambda_5, lambda_6 are read as in
eq. 16, under the table's ``reading`` (:func:`controller.paper.reading_gains`). With ``limits``
(``baseline-limited``) the same anti-windup and boxes as the LuGre law: F2_hat in
[0, upper thrust bound], b_hat inside the stable box |b_hat - m (k1 + k2)| <= rho J2; without
(``baseline``) only the thrust bounds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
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
from controller.law_tables import estimates_table, pop_reading
from controller.lugre_params import check_box
from controller.paper import TABLE2
from protocol.errors import ConfigError


@dataclass(frozen=True)
class BaselineParams:
    """Gains (effective, SI), initial estimates and boxes of eq. 20.

    :param gain_F2_N_per_m: g_F2 of dF2_hat/dt = -g_F2 e2.
    :param gain_b_N_s2_per_m3: g_b of db_hat/dt = -g_b x2 e2.
    :param F20_N: initial F2_hat (Table 2's F0).
    :param b0_N_s_per_m: initial b_hat (Table 2's b = 8e6 N/(mm/s)).
    :param feedback_mass_kg: the m of the feedback term in SI (0: the plant's mass).
    :param limits: False: no boxes and no anti-windup, only the thrust bounds.
    """

    k1_per_s: float = TABLE2["k1_per_s"]
    k2_per_s: float = TABLE2["k2_per_s"]
    gain_F2_N_per_m: float = 0.0
    gain_b_N_s2_per_m3: float = 0.0
    F20_N: float = TABLE2["F0_N"]
    b0_N_s_per_m: float = TABLE2["b_N_s_per_m"]
    F2_min_N: float = 0.0
    F2_max_N: float | None = None
    b_min_N_s_per_m: float = 0.0
    b_max_N_s_per_m: float = math.inf
    stability_margin: float = 0.5
    freeze_on_saturation: bool = True
    feedback_mass_kg: float = 0.0
    limits: bool = True

    def __post_init__(self) -> None:
        check_positive("k1_per_s", self.k1_per_s)
        check_positive("k2_per_s", self.k2_per_s)
        for name in (
            "gain_F2_N_per_m",
            "gain_b_N_s2_per_m3",
            "stability_margin",
            "feedback_mass_kg",
        ):
            check_nonnegative(name, getattr(self, name))
        check_finite("F20_N", self.F20_N)
        check_finite("b0_N_s_per_m", self.b0_N_s_per_m)
        check_box("F2_min_N", self.F2_min_N, "F2_max_N", self.F2_max_N)
        check_box("b_min_N_s_per_m", self.b_min_N_s_per_m, "b_max_N_s_per_m", self.b_max_N_s_per_m)
        for flag in ("freeze_on_saturation", "limits"):
            if not isinstance(getattr(self, flag), bool):
                raise ConfigError(f"{flag}: expected true or false, got {getattr(self, flag)!r}")


@dataclass(frozen=True)
class BaselineState:
    F2_hat_N: float
    b_hat_N_s_per_m: float


class BaselineLaw:
    """Eq. 20; projection and anti-windup unless ``params.limits`` is False."""

    name = "baseline"

    def __init__(self, plant: PlantSpec, params: BaselineParams | None = None) -> None:
        self.plant = plant
        p = params or BaselineParams()
        f_max = plant.thrust_max_N if p.F2_max_N is None else p.F2_max_N
        check_box("F2_min_N", p.F2_min_N, "F2_max_N", f_max)
        margin = p.stability_margin if p.limits else 0.0
        b_box = bs.viscous_box(
            plant, "b", (p.b_min_N_s_per_m, p.b_max_N_s_per_m), p.k1_per_s, p.k2_per_s, margin
        )
        self.params = p
        self.box_F2 = (p.F2_min_N, f_max)
        self.box_b = b_box
        if not p.limits:
            self.box_F2 = self.box_b = (-math.inf, math.inf)
        self.feedback_mass_kg = p.feedback_mass_kg or plant.mass_kg

    @classmethod
    def from_config(cls, plant: PlantSpec, gains: Mapping[str, Any]) -> BaselineLaw:
        """The law from a config table of :class:`BaselineParams` fields, or lambda5/lambda6."""
        table = estimates_table(gains, plant, cls.name, "baseline")
        reading = pop_reading(table, cls.name)
        if "lambda5" in table or "lambda6" in table:
            if not ("lambda5" in table and "lambda6" in table):
                raise ConfigError(f"{cls.name}: give both lambda5 and lambda6 or neither")
            clash = sorted(k for k in table if k.startswith("gain_") or k == "feedback_mass_kg")
            if clash:
                raise ConfigError(f"{cls.name}: give either lambda5/lambda6 or {clash[0]}")
            (g_f, g_b), _, m_fb = paper.reading_gains(
                reading,
                plant.mass_kg,
                (
                    check_nonnegative("lambda5", table.pop("lambda5")),
                    check_nonnegative("lambda6", table.pop("lambda6")),
                ),
            )
            table.update(gain_F2_N_per_m=g_f, gain_b_N_s2_per_m3=g_b, feedback_mass_kg=m_fb)
        return cls(plant, BaselineParams(**params_from_table(BaselineParams, table, cls.name)))

    def initial_state(self, measurement: Measurement, reference: Reference) -> BaselineState:
        p = self.params
        return BaselineState(bs.clip(p.F20_N, *self.box_F2), bs.clip(p.b0_N_s_per_m, *self.box_b))

    def _adapted(self, s: BaselineState, v: float, e2: float, dt: float) -> BaselineState:
        p = self.params
        return BaselineState(
            bs.clip(s.F2_hat_N - p.gain_F2_N_per_m * e2 * dt, *self.box_F2),
            bs.clip(s.b_hat_N_s_per_m - p.gain_b_N_s2_per_m3 * v * e2 * dt, *self.box_b),
        )

    def step(
        self, state: BaselineState, measurement: Measurement, reference: Reference
    ) -> tuple[BaselineState, Command]:
        p = self.params
        v, dt = measurement.velocity_m_per_s, measurement.dt_s
        err = bs.errors(p.k1_per_s, measurement, reference)
        fb = bs.feedback_N(self.feedback_mass_kg, p.k1_per_s, p.k2_per_s, err, reference)
        new = self._adapted(state, v, err.e2_m_per_s, dt) if dt > 0.0 else state
        u_raw = fb + new.F2_hat_N + new.b_hat_N_s_per_m * v
        held = False
        if p.limits and p.freeze_on_saturation and dt > 0.0:
            u_hold = fb + state.F2_hat_N + state.b_hat_N_s_per_m * v
            alpha = bs.admissible_fraction(self.plant, u_raw, u_hold)
            if alpha < 1.0:
                new = BaselineState(
                    state.F2_hat_N + alpha * (new.F2_hat_N - state.F2_hat_N),
                    state.b_hat_N_s_per_m + alpha * (new.b_hat_N_s_per_m - state.b_hat_N_s_per_m),
                )
                u_raw, held = fb + new.F2_hat_N + new.b_hat_N_s_per_m * v, True
        u, sat = bs.bounded(self.plant, u_raw)
        diag = Diagnostics(
            speed_error_m_per_s=err.e2_m_per_s,
            load_estimate_N=new.F2_hat_N,
            friction_estimate_N=new.b_hat_N_s_per_m * v,
            j2_estimate_N_s_per_m=new.b_hat_N_s_per_m,
            saturation=sat,
            adaptation_frozen=held,
        )
        return new, Command(u, diag)
