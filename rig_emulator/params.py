"""Parameters of an emulated rig: one frozen dataclass, loaded from a TOML file and validated.

Internally everything is SI (m, s, N, kg, Pa); units are in the names. The shipped sets live in
``rig_emulator/rigs/`` (``lab.toml``, ``machine.toml`` and their hydraulic twins
``lab-hydraulic.toml``, ``machine-hydraulic.toml``); the derivation of every value is in the
comments of those files and in ``docs/rig.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError
from protocol.files import parse_toml, read_text, shipped_or_path, where
from protocol.tables import check_value, short
from rig_emulator.hydraulics import IDEAL, HydraulicParams, parse_hydraulics

RIGS_DIR = Path(__file__).resolve().parent / "rigs"

#: The DBC's pressure range (ThrustPressure, LoadPressure, gauges): 0-40 MPa.
DBC_PRESSURE_MAX_PA = 40e6


@dataclass(frozen=True)
class RigParams:
    """One rig (lab test rig or full machine). All values SI; see ``docs/rig.md``."""

    name: str
    # --- moving mass ---------------------------------------------------------------------------
    mass_kg: float
    # --- thrust cylinders: force u = p * piston area * cylinders in the driven groups ----------
    piston_diameter_m: float
    cylinder_groups: tuple[int, ...]  # cylinders per group; group i <-> GroupMask bit i
    thrust_pressure_max_Pa: float  # relief-valve maximum: upper bound of Assumption 1
    thrust_pressure_safe_Pa: float  # set-point applied in SafeStop / when not enabled
    thrust_valve_time_constant_s: float  # first-order lag of the proportional relief valve; 0 = off
    # --- load: F = load pressure * load area (lab: load cylinders; machine: earth pressure) -----
    load_area_m2: float
    load_pressure_max_Pa: float
    load_valve_time_constant_s: float
    # --- LuGre friction (eqs. 2-3) --------------------------------------------------------------
    sigma0_N_per_m: float
    sigma1_N_s_per_m: float
    sigma2_N_s_per_m: float
    coulomb_force_N: float
    stiction_force_N: float
    stribeck_velocity_m_per_s: float
    # --- stroke (end stops hold) ----------------------------------------------------------------
    stroke_min_m: float
    stroke_max_m: float
    start_position_m: float  # default start position of the emulator (CLI --start-position-mm)
    # --- sensors --------------------------------------------------------------------------------
    encoder_resolution_m: float
    pressure_gauge_max_Pa: float
    pressure_gauge_resolution_Pa: float
    pressure_noise_std_Pa: float
    # --- hydraulic model (optional [hydraulics] section; default: the ideal plant) --------------
    hydraulics: HydraulicParams = IDEAL

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not 0 < len(self.name) <= 100:
            raise ConfigError(
                f"name: expected a string of 1-100 characters, got {short(self.name)}"
            )
        groups = self.cylinder_groups
        if isinstance(groups, list):
            object.__setattr__(self, "cylinder_groups", tuple(groups))
            groups = self.cylinder_groups
        if (
            not isinstance(groups, tuple)
            or not 1 <= len(groups) <= 4
            or not all(
                isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 64 for n in groups
            )
        ):
            raise ConfigError(
                f"cylinder_groups: expected 1 to 4 groups (GroupMask has 4 bits) of 1..64 "
                f"cylinders each, got {short(groups)}"
            )
        for f in fields(self):
            if f.name in ("name", "cylinder_groups", "hydraulics"):
                continue
            value = check_value(getattr(self, f.name), (float,), f.name)
            object.__setattr__(self, f.name, value)
        _positive = (
            ("mass_kg", 1e-3, 1e8),
            ("piston_diameter_m", 1e-3, 2.0),
            ("load_area_m2", 1e-6, 1e3),
            ("sigma0_N_per_m", 1.0, 1e14),
            ("coulomb_force_N", 1e-3, 1e9),
            ("stiction_force_N", 1e-3, 1e9),
            ("stribeck_velocity_m_per_s", 1e-9, 10.0),
            ("encoder_resolution_m", 1e-9, 1e-2),
            ("pressure_gauge_max_Pa", 1e3, DBC_PRESSURE_MAX_PA),
            ("pressure_gauge_resolution_Pa", 1e-3, 1e6),
        )
        for key, lo, hi in _positive:
            _check_range(key, getattr(self, key), lo, hi)
        _nonneg = (
            ("sigma1_N_s_per_m", 1e12),
            ("sigma2_N_s_per_m", 1e14),
            ("thrust_valve_time_constant_s", 10.0),
            ("load_valve_time_constant_s", 10.0),
            ("pressure_noise_std_Pa", 1e6),
        )
        for key, hi in _nonneg:
            _check_range(key, getattr(self, key), 0.0, hi)
        _check_range(
            "thrust_pressure_max_Pa", self.thrust_pressure_max_Pa, 1e3, DBC_PRESSURE_MAX_PA
        )
        _check_range("load_pressure_max_Pa", self.load_pressure_max_Pa, 1e-3, DBC_PRESSURE_MAX_PA)
        _check_range(
            "thrust_pressure_safe_Pa",
            self.thrust_pressure_safe_Pa,
            0.0,
            self.thrust_pressure_max_Pa,
        )
        _check_range(
            "stiction_force_N",
            self.stiction_force_N,
            self.coulomb_force_N,
            1e9,
            what="stiction must not be below the Coulomb force",
        )
        _check_range("stroke_min_m", self.stroke_min_m, -40.0, 40.0)
        _check_range(
            "stroke_max_m",
            self.stroke_max_m,
            self.stroke_min_m + 1e-3,
            40.0,
            what="must exceed stroke_min_m by at least 1 mm",
        )
        _check_range(
            "start_position_m",
            self.start_position_m,
            self.stroke_min_m,
            self.stroke_max_m,
            what="inside the stroke",
        )

    # ---- derived quantities ---------------------------------------------------------------------
    @property
    def piston_area_m2(self) -> float:
        """Area of one thrust piston."""
        return math.pi * 0.25 * self.piston_diameter_m**2

    @property
    def cylinder_count(self) -> int:
        """Thrust cylinders in all groups."""
        return sum(self.cylinder_groups)

    @property
    def all_groups_mask(self) -> int:
        """GroupMask that drives every group of this rig."""
        return (1 << len(self.cylinder_groups)) - 1

    def cylinders_in(self, group_mask: int) -> int:
        """Thrust cylinders in the groups of ``group_mask`` (bits beyond the rig ignored)."""
        return sum(n for i, n in enumerate(self.cylinder_groups) if group_mask >> i & 1)

    @property
    def thrust_force_max_N(self) -> float:
        """Upper bound of Assumption 1: relief-valve maximum on every cylinder."""
        return self.thrust_pressure_max_Pa * self.piston_area_m2 * self.cylinder_count

    @property
    def bristle_deflection_m(self) -> float:
        """Steady bristle deflection in sliding, F_C / sigma0 (machine: 0.12 mm)."""
        return self.coulomb_force_N / self.sigma0_N_per_m

    def steady_friction_N(self, velocity_m_per_s: float) -> float:
        """Steady-state LuGre friction at constant speed: g(v)*sigma0*sgn(v) + sigma2*v."""
        v = velocity_m_per_s
        s = (v > 0) - (v < 0)
        g = self.coulomb_force_N + (self.stiction_force_N - self.coulomb_force_N) * math.exp(
            -((v / self.stribeck_velocity_m_per_s) ** 2)
        )
        return s * g + self.sigma2_N_s_per_m * v


def _check_range(key: str, value: float, lo: float, hi: float, what: str = "") -> None:
    if not lo <= value <= hi:
        extra = f" ({what})" if what else ""
        raise ConfigError(f"{key}: {value!r} is outside the valid range [{lo:g}, {hi:g}]{extra}")


# ---- TOML ---------------------------------------------------------------------------------------

#: TOML section -> keys. Every key is required, no other key is accepted.
SECTIONS: dict[str, tuple[str, ...]] = {
    "rig": ("name", "mass_kg"),
    "thrust": (
        "piston_diameter_m",
        "cylinder_groups",
        "thrust_pressure_max_Pa",
        "thrust_pressure_safe_Pa",
        "thrust_valve_time_constant_s",
    ),
    "load": ("load_area_m2", "load_pressure_max_Pa", "load_valve_time_constant_s"),
    "friction": (
        "sigma0_N_per_m",
        "sigma1_N_s_per_m",
        "sigma2_N_s_per_m",
        "coulomb_force_N",
        "stiction_force_N",
        "stribeck_velocity_m_per_s",
    ),
    "stroke": ("stroke_min_m", "stroke_max_m", "start_position_m"),
    "sensors": (
        "encoder_resolution_m",
        "pressure_gauge_max_Pa",
        "pressure_gauge_resolution_Pa",
        "pressure_noise_std_Pa",
    ),
}


#: key -> its section
_SECTION_OF = {key: section for section, keys in SECTIONS.items() for key in keys}


def parse_rig(text: str, source: str = "<string>") -> RigParams:
    """Parse the TOML ``text`` of a rig file into :class:`RigParams`.

    :raises ConfigError: a TOML syntax error, an unknown or missing key or section, or a bad value;
        the message names the key, the file and (where found) the line.
    """
    doc = parse_toml(text, source)
    values: dict[str, Any] = {}
    if "hydraulics" in doc:
        values["hydraulics"] = parse_hydraulics(doc.pop("hydraulics"), source)
    for section, content in doc.items():
        if section not in SECTIONS:
            raise ConfigError(
                f"{where(text, source, section)}: unknown section [{section}] "
                f"(valid: {', '.join(SECTIONS)}, hydraulics)"
            )
        if not isinstance(content, dict):
            raise ConfigError(
                f"{where(text, source, section)}: [{section}] must be a table, got {short(content)}"
            )
        for key, value in content.items():
            if key not in SECTIONS[section]:
                raise ConfigError(
                    f"{where(text, source, key, section)}: unknown key {section}.{key} "
                    f"(valid in [{section}]: {', '.join(SECTIONS[section])})"
                )
            values[key] = value
    for section, keys in SECTIONS.items():
        for key in keys:
            if key not in values:
                raise ConfigError(f"{source}: missing key {section}.{key}")
    try:
        return RigParams(**values)
    except ConfigError as err:
        key = str(err).split(":", 1)[0]
        raise ConfigError(f"{where(text, source, key, _SECTION_OF.get(key))}: {err}") from err


def load_rig(name_or_path: str) -> RigParams:
    """Load a rig: the name of a shipped one (``"lab"``, ``"machine-hydraulic"``, ...) or a path
    to a TOML file.

    :raises ConfigError: unknown rig name, unreadable file, or an invalid file (key named).
    """
    path = shipped_or_path(name_or_path, RIGS_DIR, "rig")
    text = read_text(path, "rig")
    return parse_rig(text, source=str(path))
