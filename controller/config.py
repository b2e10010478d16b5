"""The controller's configuration: its datasheet view of the rig and the gains of each law.

One TOML file per rig (``controller/configs/lab.toml``, ``machine.toml``) with these parts::

    [plant]          mass, thrust cylinders, pressure bound, period, encoder, friction datasheet
    [trajectory]     smoothing of speed changes
    [laws.<name>]    one table per law configuration (lugre, lugre-tuned, baseline, pid, ...)
    [fmu]            (optional) an FMU controller's variables (controller/fmu_model.py)

The controller never imports the rig emulator and never reads its rig file: these are the values
a control engineer would take from the rig's datasheet, and the emulated (or real) plant may
differ from them. A rig file in the emulator's format is refused. Unknown keys, values of the
wrong type and out-of-range values are one-line errors that name the key and the file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.api import PlantSpec, check_nonnegative, check_positive
from controller.trajectory import TrajectoryParams
from protocol.errors import ConfigError
from protocol.files import parse_toml, read_text, shipped_names, shipped_or_path
from protocol.tables import check_value, short

CONFIGS_DIR = Path(__file__).resolve().parent / "configs"
#: The DBC's range of ThrustPressure (0-40 MPa).
DBC_PRESSURE_MAX_PA = 40e6

PLANT_KEYS: dict[str, bool] = {  # key -> required
    "name": True,
    "mass_kg": True,
    "piston_diameter_m": True,
    "cylinder_groups": True,
    "group_mask": True,
    "thrust_pressure_max_Pa": True,
    "thrust_min_N": False,
    "period_s": True,
    "encoder_resolution_m": True,
    "viscous_N_s_per_m": False,
    "sigma0_N_per_m": False,
    "coulomb_N": False,
    "stiction_N": False,
    "stribeck_m_per_s": False,
    "top_speed_m_per_s": False,
    "load_N": False,
}


@dataclass(frozen=True)
class RigConfig:
    """The controller's view of one rig plus its law tables (SI)."""

    name: str
    mass_kg: float
    piston_diameter_m: float
    cylinder_groups: tuple[int, ...]
    group_mask: int
    thrust_pressure_max_Pa: float
    period_s: float
    encoder_resolution_m: float
    thrust_min_N: float = 0.0
    viscous_N_s_per_m: float = 0.0
    sigma0_N_per_m: float = 0.0
    coulomb_N: float = 0.0
    stiction_N: float = 0.0
    stribeck_m_per_s: float = 0.0
    top_speed_m_per_s: float = 0.0
    load_N: float = 0.0
    trajectory: TrajectoryParams = field(default_factory=TrajectoryParams)
    laws: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    fmu: Mapping[str, Any] = field(default_factory=dict)
    source: str = "<built>"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"plant.name: expected a non-empty string, got {self.name!r}")
        groups = (
            tuple(self.cylinder_groups) if isinstance(self.cylinder_groups, list | tuple) else None
        )
        if (
            not groups
            or len(groups) > 4
            or not all(
                isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 64 for n in groups
            )
        ):
            raise ConfigError(
                f"plant.cylinder_groups: expected 1-4 groups (GroupMask has 4 bits) of 1..64 "
                f"cylinders each, got {short(self.cylinder_groups)}"
            )
        object.__setattr__(self, "cylinder_groups", groups)
        mask = self.group_mask
        if (
            isinstance(mask, bool)
            or not isinstance(mask, int)
            or not 1 <= mask < (1 << len(groups))
        ):
            raise ConfigError(
                f"plant.group_mask: {mask!r} must select at least one of the {len(groups)} "
                f"group(s): 1..{(1 << len(groups)) - 1}"
            )
        for key in (
            "mass_kg",
            "piston_diameter_m",
            "thrust_pressure_max_Pa",
            "period_s",
            "encoder_resolution_m",
        ):
            check_positive(f"plant.{key}", getattr(self, key))
        for key in (
            "thrust_min_N",
            "viscous_N_s_per_m",
            "sigma0_N_per_m",
            "coulomb_N",
            "stiction_N",
            "stribeck_m_per_s",
            "top_speed_m_per_s",
            "load_N",
        ):
            check_nonnegative(f"plant.{key}", getattr(self, key))
        if self.thrust_pressure_max_Pa > DBC_PRESSURE_MAX_PA:
            raise ConfigError(
                f"plant.thrust_pressure_max_Pa = {self.thrust_pressure_max_Pa!r} exceeds the DBC "
                f"range of ThrustPressure (0-40 MPa)"
            )
        if self.thrust_min_N >= self.thrust_max_N:
            raise ConfigError(
                f"plant.thrust_min_N = {self.thrust_min_N!r} must be below the upper thrust bound "
                f"{self.thrust_max_N:.6g} N (inverted bounds)"
            )

    # ---- derived ----------------------------------------------------------------------------
    @property
    def piston_area_m2(self) -> float:
        return math.pi * 0.25 * self.piston_diameter_m**2

    @property
    def driven_cylinders(self) -> int:
        """Cylinders in the groups of :attr:`group_mask`."""
        return sum(n for i, n in enumerate(self.cylinder_groups) if self.group_mask >> i & 1)

    @property
    def thrust_area_m2(self) -> float:
        """Piston area that turns the valve pressure into thrust: u = p * area."""
        return self.piston_area_m2 * self.driven_cylinders

    @property
    def thrust_max_N(self) -> float:
        """Upper bound of Assumption 1: the relief-valve maximum on every driven cylinder."""
        return self.thrust_pressure_max_Pa * self.thrust_area_m2

    def plant_spec(self) -> PlantSpec:
        return PlantSpec(
            mass_kg=self.mass_kg,
            thrust_min_N=self.thrust_min_N,
            thrust_max_N=self.thrust_max_N,
            period_s=self.period_s,
            encoder_resolution_m=self.encoder_resolution_m,
            viscous_N_s_per_m=self.viscous_N_s_per_m,
            sigma0_N_per_m=self.sigma0_N_per_m,
            coulomb_N=self.coulomb_N,
            stiction_N=self.stiction_N,
            stribeck_m_per_s=self.stribeck_m_per_s,
            load_N=self.load_N,
        )

    def law_table(self, name: str) -> dict[str, Any]:
        """A copy of ``[laws.<name>]`` (empty if the config has none)."""
        return dict(self.laws.get(name, {}))


def _check_keys(
    section: str, table: Mapping[str, Any], valid: Mapping[str, bool], source: str
) -> None:
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key {section}.{unknown[0]} (valid: {', '.join(valid)})"
        )
    missing = [k for k, required in valid.items() if required and k not in table]
    if missing:
        raise ConfigError(f"{source}: missing key {section}.{missing[0]}")


def parse_config(text: str, source: str = "<string>") -> RigConfig:
    """Parse a controller config (a datasheet; an emulator's rig file is refused).

    :raises ConfigError: TOML syntax, an unknown or missing key, or a bad value (key named).
    """
    doc = parse_toml(text, source)
    if "rig" in doc and "plant" not in doc:
        raise ConfigError(
            f"{source}: is the emulator's rig file, not a controller datasheet; "
            "the controller gets its own ([plant], [trajectory], [laws.*]), e.g. "
            f"{', '.join(shipped_names(CONFIGS_DIR))}"
        )
    unknown = sorted(set(doc) - {"plant", "trajectory", "laws", "fmu"})
    if unknown:
        raise ConfigError(
            f"{source}: unknown section [{unknown[0]}] "
            "(valid: [plant], [trajectory], [laws.*], [fmu])"
        )
    plant = doc.get("plant")
    if not isinstance(plant, dict):
        raise ConfigError(f"{source}: missing section [plant]")
    _check_keys("plant", plant, PLANT_KEYS, source)
    for key, value in plant.items():
        kinds = (
            (int,)
            if key == "group_mask"
            else (list,)
            if key == "cylinder_groups"
            else (str,)
            if key == "name"
            else (float,)
        )
        if kinds != (list,):
            try:
                check_value(value, kinds, f"plant.{key}")
            except ConfigError as err:
                raise ConfigError(f"{source}: {err}") from None
    trajectory = doc.get("trajectory", {})
    if not isinstance(trajectory, dict):
        raise ConfigError(f"{source}: [trajectory] must be a table, got {short(trajectory)}")
    _check_keys("trajectory", trajectory, {"speed_ramp_s": False}, source)
    if "speed_ramp_s" in trajectory:
        try:
            check_value(trajectory["speed_ramp_s"], (float,), "trajectory.speed_ramp_s")
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}") from None
    laws = doc.get("laws", {})
    if not isinstance(laws, dict) or not all(isinstance(v, dict) for v in laws.values()):
        raise ConfigError(f"{source}: [laws] must hold tables [laws.<name>]")
    fmu = doc.get("fmu", {})
    if not isinstance(fmu, dict):
        raise ConfigError(f"{source}: [fmu] must be a table, got {short(fmu)}")
    try:
        return RigConfig(
            **plant,
            trajectory=TrajectoryParams(**trajectory),
            laws=laws,
            fmu=fmu,
            source=source,
        )
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from err
    except (TypeError, ValueError, OverflowError) as err:
        raise ConfigError(f"{source}: {err}") from err


def load_config(name_or_path: str | Path) -> RigConfig:
    """``"lab"``, ``"machine"`` (shipped datasheets) or a path to a TOML file.

    :raises ConfigError: unknown name, unreadable or invalid file.
    """
    path = shipped_or_path(name_or_path, CONFIGS_DIR, "datasheet", "--datasheet")
    text = read_text(path, "--datasheet")
    return parse_config(text, source=str(path))
