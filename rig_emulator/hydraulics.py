"""The rig's hydraulic circuit: parameters of the ``[hydraulics]`` section and its pure laws.

``model = "ideal"`` (the default, and what a rig file without the section gets) is the paper's
idealised force source: the chamber pressure is the relief valve's set-point behind a first-order
lag (``rig_emulator.plant``). ``model = "compressible"`` makes the pressures states of the oil
(``rig_emulator.compressible``), for the thrust chamber and, on the lab rig, the load chamber::

    C(x) dp/dt = Q_supply - Q_relief(p - p_c) - A dx/dt - leak p

- ``C(x)`` is the chamber's hydraulic capacitance, oil plus hose: ``V(x) / beta_oil +
  V_hose / beta_hose`` with ``V(x) = A (x - stroke_min) + V_hose`` for the thrust cylinder and
  ``A (stroke_max - x) + V_hose`` for the load cylinder it pushes in; ``beta_eff = V / C``.
- ``Q_supply``: the pressure-compensated flow control valve's set flow, limited by the pump
  (the thrust circuit is served first, the load circuit gets what is left).
- ``Q_relief``: the proportional relief valve as a pressure-controlled orifice with the linear
  p-Q characteristic of its datasheet (conductance = rated flow / pressure override), smoothed over
  ``relief_cracking_band_Pa`` around its cracking pressure ``p_c``. ``p_c`` follows the command
  through a play (hysteresis, ``*_relief_hysteresis_Pa`` wide) and the spool lag (the rig's
  ``*_valve_time_constant_s``); it never goes below ``*_relief_min_pressure_Pa`` (the valve's
  pressure at zero current). The valve amplifier is calibrated at the set flow: a blocked
  cylinder settles exactly at the commanded pressure.

Pure: no I/O. SI units in every name. Sources of the shipped values: ``docs/rig.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from protocol.errors import ConfigError

MODELS = ("ideal", "compressible")
LOAD_CIRCUITS = ("cylinder", "direct")


@dataclass(frozen=True)
class HydraulicParams:
    """The ``[hydraulics]`` section of a rig file (SI). ``model = "ideal"`` ignores the rest."""

    model: str = "ideal"
    #: "cylinder": the load is a load-simulation cylinder behind relief valve 13 (lab);
    #: "direct": the load acts at once (earth pressure on a machine's cutter head), as ideal.
    load_circuit: str = "cylinder"
    oil_bulk_modulus_Pa: float = 1.6e9
    hose_bulk_modulus_Pa: float = 0.5e9  # equivalent bulk modulus of the hose walls' expansion
    pump_flow_max_m3_per_s: float = 3.333e-4
    leakage_m3_per_s_per_Pa: float = 1e-14  # internal leakage of one cylinder, per Pa
    relief_cracking_band_Pa: float = 0.2e6
    # --- thrust circuit: per group (flow control valve + relief valve per control set) ----------
    thrust_hose_volume_m3: float = 1.5e-3  # per cylinder, with the cap-end dead volume
    thrust_supply_flow_m3_per_s: float = 2.0e-4  # per group
    thrust_relief_conductance_m3_per_s_per_Pa: float = 1.667e-10  # per group
    thrust_relief_hysteresis_Pa: float = 0.5e6
    thrust_relief_min_pressure_Pa: float = 0.5e6
    # --- load circuit (load_circuit = "cylinder") -------------------------------------------------
    load_hose_volume_m3: float = 1.5e-3
    load_supply_flow_m3_per_s: float = 0.5e-4
    load_relief_conductance_m3_per_s_per_Pa: float = 1.667e-10
    load_relief_hysteresis_Pa: float = 0.5e6
    load_relief_min_pressure_Pa: float = 0.5e6

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ConfigError(f"model: {self.model!r} is not one of {', '.join(MODELS)}")
        if self.load_circuit not in LOAD_CIRCUITS:
            raise ConfigError(
                f"load_circuit: {self.load_circuit!r} is not one of {', '.join(LOAD_CIRCUITS)}"
            )
        for f in fields(self):
            if f.name in ("model", "load_circuit"):
                continue
            value = getattr(self, f.name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
            ):
                raise ConfigError(f"{f.name}: expected a finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        ranges = (
            ("oil_bulk_modulus_Pa", 1e7, 1e11),
            ("hose_bulk_modulus_Pa", 1e7, 1e12),
            ("pump_flow_max_m3_per_s", 1e-7, 1.0),
            ("leakage_m3_per_s_per_Pa", 0.0, 1e-9),
            ("relief_cracking_band_Pa", 1e2, 5e6),
            ("thrust_hose_volume_m3", 1e-6, 1.0),
            ("thrust_supply_flow_m3_per_s", 1e-7, 1.0),
            ("thrust_relief_conductance_m3_per_s_per_Pa", 1e-14, 1e-6),
            ("thrust_relief_hysteresis_Pa", 0.0, 5e6),
            ("thrust_relief_min_pressure_Pa", 0.0, 5e6),
            ("load_hose_volume_m3", 1e-6, 1.0),
            ("load_supply_flow_m3_per_s", 0.0, 1.0),
            ("load_relief_conductance_m3_per_s_per_Pa", 1e-14, 1e-6),
            ("load_relief_hysteresis_Pa", 0.0, 5e6),
            ("load_relief_min_pressure_Pa", 0.0, 5e6),
        )
        for key, lo, hi in ranges:
            value = getattr(self, key)
            if not lo <= value <= hi:
                raise ConfigError(f"{key}: {value!r} is outside the valid range [{lo:g}, {hi:g}]")

    @property
    def compressible(self) -> bool:
        return self.model == "compressible"

    @property
    def load_cylinder(self) -> bool:
        """True when the load pressure is a compressible chamber state."""
        return self.compressible and self.load_circuit == "cylinder"


IDEAL = HydraulicParams()


def parse_hydraulics(table: Any, source: str) -> HydraulicParams:
    """The ``[hydraulics]`` table of a rig file; unknown keys and bad values name themselves.

    :raises ConfigError: not a table, an unknown key, or a value outside its range.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [hydraulics] must be a table, got {table!r}")
    valid = [f.name for f in fields(HydraulicParams)]
    for key in table:
        if key not in valid:
            raise ConfigError(
                f"{source}: unknown key hydraulics.{key} "
                f"(valid in [hydraulics]: {', '.join(valid)})"
            )
    try:
        return HydraulicParams(**table)
    except ConfigError as err:
        raise ConfigError(f"{source}: hydraulics.{err}") from err


# ---- laws -------------------------------------------------------------------------------------


def relief_flow(conductance: float, band_Pa: float, dp_Pa: float) -> tuple[float, float]:
    """Flow through a relief valve ``dp_Pa`` above its cracking pressure, and d(flow)/d(dp).

    The linear p-Q characteristic ``G * max(0, dp)`` smoothed by a hyperbola of half-width
    ``band_Pa``: ``G (dp + sqrt(dp^2 + band^2)) / 2``.
    """
    root = math.sqrt(dp_Pa * dp_Pa + band_Pa * band_Pa)
    return 0.5 * conductance * (dp_Pa + root), 0.5 * conductance * (1.0 + dp_Pa / root)


def calibrated_cracking_Pa(
    setting_Pa: float,
    supply_m3_per_s: float,
    leak_m3_per_s_per_Pa: float,
    conductance: float,
    band_Pa: float,
) -> float:
    """Cracking pressure at which a blocked chamber settles at ``setting_Pa``.

    In steady state the relief passes the supply less the leakage, q = Q - leak * p; the inverse of
    :func:`relief_flow` gives the pressure above cracking for it, dp = q/G - band^2 / (4 q/G).
    With no flow left for the relief (leakage >= supply) the valve stays closed at the setting.
    """
    q = (supply_m3_per_s - leak_m3_per_s_per_Pa * setting_Pa) / conductance
    if q <= 0.0:
        return setting_Pa
    return setting_Pa - (q - band_Pa * band_Pa / (4.0 * q))


def play_Pa(previous_Pa: float, command_Pa: float, width_Pa: float) -> float:
    """Hysteresis of the valve's setting: a play (backlash) of total width ``width_Pa``."""
    half = 0.5 * width_Pa
    if command_Pa > previous_Pa + half:
        return command_Pa - half
    if command_Pa < previous_Pa - half:
        return command_Pa + half
    return previous_Pa


def thrust_capacitance_m3_per_Pa(
    h: HydraulicParams, area_m2: float, cylinders: int, stroke_m: float
) -> float:
    """C of the driven thrust chambers at ``stroke_m`` = x - stroke_min (oil + hoses)."""
    volume = area_m2 * max(stroke_m, 0.0) + h.thrust_hose_volume_m3
    return cylinders * (
        volume / h.oil_bulk_modulus_Pa + h.thrust_hose_volume_m3 / h.hose_bulk_modulus_Pa
    )


def load_capacitance_m3_per_Pa(h: HydraulicParams, area_m2: float, stroke_left_m: float) -> float:
    """C of the load chamber with ``stroke_left_m`` = stroke_max - x of its piston left."""
    volume = area_m2 * max(stroke_left_m, 0.0) + h.load_hose_volume_m3
    return volume / h.oil_bulk_modulus_Pa + h.load_hose_volume_m3 / h.hose_bulk_modulus_Pa


def supply_flows_m3_per_s(h: HydraulicParams, groups: int) -> tuple[float, float]:
    """(thrust, load) supply flows: the flow control valves' settings within the pump's flow."""
    thrust = min(h.thrust_supply_flow_m3_per_s * groups, h.pump_flow_max_m3_per_s)
    load = (
        min(h.load_supply_flow_m3_per_s, h.pump_flow_max_m3_per_s - thrust)
        if h.load_cylinder
        else 0.0
    )
    return thrust, max(load, 0.0)


def effective_bulk_modulus_Pa(h: HydraulicParams, volume_m3: float, hose_m3: float) -> float:
    """beta_eff = V / C of a chamber of total ``volume_m3`` of which ``hose_m3`` is hose."""
    return volume_m3 / (volume_m3 / h.oil_bulk_modulus_Pa + hose_m3 / h.hose_bulk_modulus_Pa)


@dataclass(frozen=True)
class ValveState:
    """The relief valves' own state: cracking pressures (spool lag) and settings (hysteresis)."""

    thrust_cracking_Pa: float
    load_cracking_Pa: float
    thrust_setting_Pa: float
    load_setting_Pa: float
