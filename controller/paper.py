"""The paper's numbers (Table 2, section 5) and the readings of eq. 10/16/20.

The shipped ``lugre`` and ``baseline`` use the reading ``errors-in-mm`` (:func:`reading_gains`):
m = 3e5 and lambda are numbers multiplying errors in mm, no limits beyond the thrust bounds.
``lugre-limited`` and ``baseline-limited`` use ``lambda-m-mm`` below, with projection and
anti-windup. The text below explains that older reading.

Units of Table 2 (the project's reading, docs/rig.md "Units"): lengths are mm, forces newtons.

Adaptation scaling. Eq. 16 prints dF_hat/dt = -(lambda_1/m) e2 with lambda "unit 1". In SI with the
lab's lambda = 1000 and m = 970 kg that is 1.03 N/s per m/s of speed error: F_hat moves by 1 mN
per second at 1 mm/s of error, nothing next to a 300 kN load or the paper's F0 = 4.5 MN. No
consistent unit system rescues it: the printed law is dimensionally consistent only with lambda_1
in kg^2/s^2, and Table 2's values are then simply far too small (section "adaptation scaling" of
docs/controller.md has the numbers). The reading that works, and that reproduces the paper's
figures (convergence within seconds, thrust at its bound at the start, ripples in the lab), is

    lambda_i * m instead of lambda_i / m, in the paper's working units (N, mm, s):
    dF_hat/dt [N/s]           = -lambda_1 m e2 [mm/s]
    dJ1_hat/dt [N/mm/s]       = -lambda_2 m z_hat [mm] e2 [mm/s]
    dJ2_hat/dt [N/(mm/s)/s]   = -lambda_3 m x2 [mm/s] e2 [mm/s]
    h [mm/s]                  = -(lambda_4 / m) e2 [mm/s]      (as printed: unit-free)

i.e. the parameter laws adapt the per-unit-mass parameters F/m, J1/m, J2/m (the weights of V3 read
as 1/(2 lambda_i m^2)), while the observer injection h is dimensionally sound as printed (its V3
weight J1/(2 lambda_4) already carries J1; lambda_4 m would be 2e5 on the lab, absurd). In SI the
effective gains are below; :func:`adaptation_gains` computes them.
"""

from __future__ import annotations

from typing import Final

MM: Final = 1e-3

#: Table 2, in SI under the project's unit reading (lengths in mm).
TABLE2: Final[dict[str, float]] = {
    "mass_kg": 3e5,
    "k1_per_s": 1.5,
    "k2_per_s": 3.0,
    "load_N": 4e6,
    "stiction_N": 8e6,
    "coulomb_N": 6e6,
    "stribeck_m_per_s": 0.3 * MM,
    "sigma0_N_per_m": 5e7 / MM,
    "sigma1_N_s_per_m": 200 / MM,
    "sigma2_N_s_per_m": 8e6 / MM,
    "b_N_s_per_m": 8e6 / MM,
    "lambda1": 5000.0,
    "lambda2": 5000.0,
    "lambda3": 5000.0,
    "lambda4": 200.0,
    "lambda5": 5000.0,
    "lambda6": 5000.0,
    "J10_N_per_m": 4e7 / MM,
    "J20_N_s_per_m": 6e6 / MM,
    "F0_N": 4.5e6,
}

#: How Table 2 chose each initial estimate against the machine's own value: J1_hat(0) = 0.8 sigma0,
#: J2_hat(0) = 0.75 (sigma1 + sigma2), F_hat(0) = 1.125 F, b_hat(0) = sigma2. The reading
#: ``table2-ratios`` (section 5: "the other parameters were set the same way as those in
#: simulations") gives a rig's laws the same ratios against the controller's datasheet of that
#: rig; ``table2-values`` keeps Table 2's numbers as printed.
TABLE2_RATIOS: Final[dict[str, float]] = {
    "J10_per_sigma0": TABLE2["J10_N_per_m"] / TABLE2["sigma0_N_per_m"],
    "J20_per_J2": TABLE2["J20_N_s_per_m"]
    / (TABLE2["sigma1_N_s_per_m"] + TABLE2["sigma2_N_s_per_m"]),
    "F0_per_F": TABLE2["F0_N"] / TABLE2["load_N"],
    "b0_per_sigma2": TABLE2["b_N_s_per_m"] / TABLE2["sigma2_N_s_per_m"],
}

#: The readings of the initial estimates and of g(v) (a law table's ``estimates`` key).
ESTIMATES: Final = ("table2-values", "table2-ratios")

#: Section 5: the lab rig's controller settings ("the other parameters ... as in simulations").
LAB: Final[dict[str, float]] = {
    "mass_kg": 970.0,
    "lambda": 1000.0,  # "the adaptation gain was set as 1000": lambda_1-3 and lambda_5-6
    "J10_N_per_m": 4e6 / MM,  # "J1 was set to 4e6", N/mm
    "period_s": 0.08,
}


def adaptation_gains(
    mass_kg: float, lambda_F: float, lambda_J1: float, lambda_J2: float, lambda_z: float
) -> dict[str, float]:
    """Effective SI gains of :class:`controller.lugre.LuGreParams` from the paper's lambda_1-4.

    The reading: lambda_i * m in N, mm, s for the parameter laws, lambda_4 / m for h.
    """
    return {
        "gain_F_N_per_m": lambda_F * mass_kg / MM,
        "gain_J1_N_per_m3": lambda_J1 * mass_kg / MM**3,
        "gain_J2_N_s2_per_m3": lambda_J2 * mass_kg / MM**3,
        "gain_z": lambda_z / mass_kg,
    }


def baseline_gains(mass_kg: float, lambda_F2: float, lambda_b: float) -> dict[str, float]:
    """Effective SI gains of :class:`controller.baseline.BaselineParams` from lambda_5, lambda_6."""
    return {
        "gain_F2_N_per_m": lambda_F2 * mass_kg / MM,
        "gain_b_N_s2_per_m3": lambda_b * mass_kg / MM**3,
    }


#: The readings of eq. 16/20 the project has measured (docs/controller.md, "readings").
READINGS: Final = ("printed", "lambda-m-si", "lambda-m-mm", "errors-in-mm")


def reading_gains(
    reading: str, mass_kg: float, lambdas: tuple[float, ...], lambda_z: float | None = None
) -> tuple[tuple[float, ...], float, float]:
    """The paper's lambdas under ``reading``: (effective SI gains, g_z, feedback mass in SI).

    ``lambdas`` are those of the parameter laws, in order (F, J1, J2 for eq. 16; F2, b for eq. 20);
    the first is a force law (regressor 1), the others have a regressor in length (z_hat or x2).

    * ``printed``: eq. 16 as printed in SI, g = lambda / m.
    * ``lambda-m-si``: g = lambda * m in SI.
    * ``lambda-m-mm``: g = lambda * m in the paper's working units N, mm, s.
    * ``errors-in-mm``: m and lambda are numbers on errors in mm: the feedback term is
      m (a_d - k1 de1/dt - e1 - k2 e2) with every error in mm (m / 1e-3 in SI: 1.65 MN per mm of
      e1 on the machine), dtheta_hat/dt = -lambda phi e2 with lambda as printed (errors in mm).
    The observer injection is h = -(lambda4 / m) e2 in every reading (unit-free as printed).
    """
    if reading not in READINGS:
        raise ValueError(f"reading {reading!r} is not one of {', '.join(READINGS)}")
    gz = 0.0 if lambda_z is None else lambda_z / mass_kg
    out = []
    for i, lam in enumerate(lambdas):
        length_power = 1 if i == 0 else 3  # N/s per m/s, or (N/m)/s per m^2/s
        if reading == "printed":
            out.append(lam / mass_kg)
        elif reading == "lambda-m-si":
            out.append(lam * mass_kg)
        elif reading == "lambda-m-mm":
            out.append(lam * mass_kg / MM**length_power)
        else:
            out.append(lam / MM**length_power)
    feedback_mass = mass_kg / MM if reading == "errors-in-mm" else mass_kg
    return tuple(out), gz, feedback_mass


def printed_gains(mass_kg: float, lambda_F: float) -> dict[str, float]:
    """Eq. 16 as printed (lambda / m) in SI and in (N, mm): the effective g_F in N/s per m/s."""
    return {
        "si_N_per_m": lambda_F / mass_kg,
        "n_mm_N_per_m": lambda_F / mass_kg / MM,
    }
