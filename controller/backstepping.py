"""What the two backstepping laws (eq. 10 and eq. 20) share: errors, feedback term, projection.

Errors (section 3.1): e1 = x1 - x1d, x2d = dx1d/dt - k1 e1, e2 = x2 - x2d. The derivative de1/dt in
eq. 7-10 is x2 - dx1d/dt and needs the *measured* (estimated) velocity x2: it is not a free signal.

Feedback term of eq. 8/10/20: m (d2x1d/dt2 - k1 de1/dt - e1 - k2 e2).

Anti-windup: an adaptation step that would drive the unbounded thrust beyond a bound of
Assumption 1, further than holding the estimates would, is cut to the fraction that brings the
thrust exactly to the bound (0 when it already lies beyond: the adaptation is frozen). Adaptation
that brings the thrust back towards the admissible range always runs. Parameter estimates are
also projected onto boxes (``clip``); the box of the viscous estimate is what keeps the sampled
loop stable (docs/controller.md, "discrete-time bound").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.api import Measurement, PlantSpec, Reference, Saturation
from protocol.errors import ConfigError


@dataclass(frozen=True)
class Errors:
    """e1, de1/dt (with the measured velocity), x2d and e2 at one step."""

    e1_m: float
    e1_dot_m_per_s: float
    x2d_m_per_s: float
    e2_m_per_s: float


def errors(k1_per_s: float, measurement: Measurement, reference: Reference) -> Errors:
    """The backstepping errors of section 3.1 at this step."""
    e1 = measurement.position_m - reference.x_d_m
    e1_dot = measurement.velocity_m_per_s - reference.v_d_m_per_s
    x2d = reference.v_d_m_per_s - k1_per_s * e1
    return Errors(e1, e1_dot, x2d, measurement.velocity_m_per_s - x2d)


def feedback_N(
    mass_kg: float, k1_per_s: float, k2_per_s: float, err: Errors, reference: Reference
) -> float:
    """m (a_d - k1 de1/dt - e1 - k2 e2): the model-free part of eq. 10 and eq. 20.

    Note the dimensions: e1 enters with an implicit gain of 1 s^-2 (the paper's V2 adds e1^2 and
    e2^2), so this term is m * (acceleration).
    """
    return mass_kg * (
        reference.a_d_m_per_s2
        - k1_per_s * err.e1_dot_m_per_s
        - err.e1_m
        - k2_per_s * err.e2_m_per_s
    )


def stable_viscous_box(
    plant: PlantSpec, k1_per_s: float, k2_per_s: float, margin: float
) -> tuple[float, float]:
    """The box keeping |J2_hat - m (k1 + k2)| <= margin * J2 (datasheet J2; no box if unknown).

    Sampled at T with the plant's viscous time constant m/J2 << T, the velocity over a period is
    (u - rest)/J2 and u holds (J2_hat - m (k1 + k2)) x2 from the last period: the loop's pole is
    (J2_hat - m (k1 + k2)) / J2, so the viscous estimate must stay inside this box.
    """
    if plant.viscous_N_s_per_m <= 0.0 or margin <= 0.0:
        return -math.inf, math.inf
    centre = plant.mass_kg * (k1_per_s + k2_per_s)
    half = margin * plant.viscous_N_s_per_m
    return centre - half, centre + half


def viscous_box(
    plant: PlantSpec,
    name: str,
    box: tuple[float, float],
    k1_per_s: float,
    k2_per_s: float,
    margin: float,
) -> tuple[float, float]:
    """A law's viscous-estimate box ``box`` (J2_hat or b_hat, N*s/m) cut to the stable box.

    :param name: the estimate's name in the message (``J2`` or ``b``).
    :raises ConfigError: the two boxes do not meet.
    """
    s_lo, s_hi = stable_viscous_box(plant, k1_per_s, k2_per_s, margin)
    lo, hi = max(box[0], s_lo), min(box[1], s_hi)
    if lo > hi:
        raise ConfigError(
            f"{name} box [{box[0]!r}, {box[1]!r}] N*s/m lies outside the stable box "
            f"[{s_lo:.6g}, {s_hi:.6g}] = m(k1+k2) -+ {margin} * {plant.viscous_N_s_per_m:g} N*s/m"
        )
    return lo, hi


def clip(value: float, lo: float, hi: float) -> float:
    """``value`` projected onto [lo, hi]."""
    return lo if value < lo else hi if value > hi else value


def admissible_fraction(plant: PlantSpec, u_adapted: float, u_held: float) -> float:
    """How much of this step's adaptation to apply (1: all of it, 0: freeze).

    Adapting is cut short where it would push the unbounded thrust beyond a bound of Assumption 1
    further than holding the estimates would: the estimates then move only until the thrust
    reaches the bound (an update that brings the thrust back inside always runs in full).
    """
    lo, hi = plant.thrust_min_N, plant.thrust_max_N
    if u_adapted > hi and u_adapted > u_held:
        return 0.0 if u_held >= hi else (hi - u_held) / (u_adapted - u_held)
    if u_adapted < lo and u_adapted < u_held:
        return 0.0 if u_held <= lo else (u_held - lo) / (u_held - u_adapted)
    return 1.0


def bounded(plant: PlantSpec, u_raw: float) -> tuple[float, Saturation]:
    """The thrust inside Assumption 1's bounds and the bound hit."""
    return plant.clamp(u_raw)
