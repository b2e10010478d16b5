"""A law's config table resolved into its parameter fields: the paper's ``lambda1``-``lambda4``
under a named ``reading`` (docs/controller.md, "readings of eq. 16"), the initial estimates under a
named ``estimates`` reading (Table 2's values, or Table 2's ratios against the datasheet), and the
switches that take values from the controller's datasheet of the rig (``datasheet``,
``viscous_match``).

Pure functions of the table and the datasheet; every bad value is a
:class:`~protocol.errors.ConfigError` naming the law and the key.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from controller import paper
from controller.api import PlantSpec, check_nonnegative, check_positive
from controller.paper import TABLE2
from protocol.errors import ConfigError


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


#: The fields each law's ``estimates`` reading sets, and where each comes from.
_ESTIMATE_FIELDS = {
    "lugre": (
        "J10_N_per_m",
        "J20_N_s_per_m",
        "F0_N",
        "sigma0_N_per_m",
        "coulomb_N",
        "stiction_N",
        "stribeck_m_per_s",
    ),
    "baseline": ("F20_N", "b0_N_s_per_m"),
}


def estimates_table(
    table: Mapping[str, Any], plant: PlantSpec, what: str, family: str
) -> dict[str, Any]:
    """Resolve a law table's ``estimates`` key: how the initial estimates (and, for ``lugre``,
    the nominal friction of the observer's g(v)) are chosen.

    * ``table2-values`` (the default): Table 2's numbers as printed (the parameters' defaults).
    * ``table2-ratios``: each estimate carries Table 2's ratio to the true value
      (:data:`controller.paper.TABLE2_RATIOS`), taken against the controller's datasheet of this
      rig: J1_hat(0) = 0.8 sigma0, J2_hat(0) = 0.75 J2, F_hat(0) = 1.125 F (``load_N``),
      b_hat(0) = sigma2 (``viscous_N_s_per_m``); g(v) is the datasheet's friction. Section 5:
      "the other parameters were set the same way as those in simulations".

    A field the table gives itself overrides the reading's value (one at a time: how the
    sensitivity of docs/controller.md was measured). ``family`` is ``lugre`` or ``baseline``.
    """
    out = dict(table)
    estimates = out.pop("estimates", "table2-values")
    if estimates not in paper.ESTIMATES:
        raise ConfigError(
            f"{what}: estimates = {estimates!r} is not one of {', '.join(paper.ESTIMATES)}"
        )
    if estimates == "table2-values":
        return out
    ratios = paper.TABLE2_RATIOS
    needs = {
        "sigma0_N_per_m, coulomb_N, stiction_N, stribeck_m_per_s": plant.has_friction_datasheet,
        "viscous_N_s_per_m": plant.viscous_N_s_per_m > 0.0,
        "load_N": plant.load_N > 0.0,
    }
    missing = [key for key, known in needs.items() if not known]
    if missing:
        raise ConfigError(
            f"{what}: estimates = 'table2-ratios' needs {missing[0]} in the datasheet's [plant]"
        )
    values: dict[str, float] = (
        {
            "J10_N_per_m": ratios["J10_per_sigma0"] * plant.sigma0_N_per_m,
            "J20_N_s_per_m": ratios["J20_per_J2"] * plant.viscous_N_s_per_m,
            "F0_N": ratios["F0_per_F"] * plant.load_N,
            "sigma0_N_per_m": plant.sigma0_N_per_m,
            "coulomb_N": plant.coulomb_N,
            "stiction_N": plant.stiction_N,
            "stribeck_m_per_s": plant.stribeck_m_per_s,
        }
        if family == "lugre"
        else {
            "F20_N": ratios["F0_per_F"] * plant.load_N,
            "b0_N_s_per_m": ratios["b0_per_sigma2"] * plant.viscous_N_s_per_m,
        }
    )
    for key in _ESTIMATE_FIELDS[family]:
        out.setdefault(key, values[key])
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
