"""What the bench reads of the rig file: the thrust bounds, the static friction, the encoder.

The bench judges saturation from the thrust the controller actually commanded (``ThrustCmd``)
against the rig's own bounds (Assumption 1 of the paper: the relief valve's pressure range on the
driven cylinders), and tells a stuck encoder from a held machine with the static friction. It reads
the TOML as data (the rig file the emulator is given, or the shipped one of that name); it never
imports the emulator.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError

#: one step of ThrustCmd.ThrustPressure on the wire (DBC scale)
PRESSURE_LSB_MPA = 0.001


@dataclass(frozen=True)
class RigBounds:
    """The rig's thrust bounds and what the stuck-encoder check needs (SI)."""

    piston_area_m2: float
    cylinder_groups: tuple[int, ...]
    thrust_pressure_max_Pa: float
    stiction_force_N: float
    encoder_resolution_m: float

    def thrust_kN(self, pressure_MPa: float, group_mask: int) -> float:
        """Force of ``pressure_MPa`` on the cylinders of ``group_mask``."""
        cylinders = sum(n for i, n in enumerate(self.cylinder_groups) if group_mask >> i & 1)
        return pressure_MPa * 1e6 * self.piston_area_m2 * cylinders * 1e-3

    def saturation(self, pressure_MPa: float) -> int:
        """0 inside the bounds, 1 at the lower (0 MPa), 2 at the upper (relief valve maximum)."""
        if pressure_MPa <= 0.5 * PRESSURE_LSB_MPA:
            return 1
        if pressure_MPa >= self.thrust_pressure_max_Pa * 1e-6 - 0.5 * PRESSURE_LSB_MPA:
            return 2
        return 0


def rig_path(rig: str, scenario_source: str = "") -> Path:
    """The rig file of ``rig``: a shipped name, or a path (relative to the scenario file)."""
    shipped = resources.files("rig_emulator").joinpath("rigs", f"{rig}.toml")
    if "/" not in rig and shipped.is_file():
        return Path(str(shipped))
    path = Path(rig)
    if not path.is_absolute() and scenario_source:
        beside = Path(scenario_source).parent / rig
        if beside.is_file():
            return beside
    return path


def load_bounds(path: Path) -> RigBounds:
    """:raises ConfigError: unreadable file or missing key (the emulator reports the details)."""
    try:
        data: dict[str, Any] = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        thrust, friction, sensors = data["thrust"], data["friction"], data["sensors"]
        diameter = float(thrust["piston_diameter_m"])
        return RigBounds(
            piston_area_m2=math.pi / 4 * diameter**2,
            cylinder_groups=tuple(int(n) for n in thrust["cylinder_groups"]),
            thrust_pressure_max_Pa=float(thrust["thrust_pressure_max_Pa"]),
            stiction_force_N=float(friction["stiction_force_N"]),
            encoder_resolution_m=float(sensors.get("encoder_resolution_m", 5e-6)),
        )
    except (
        OSError,
        UnicodeDecodeError,
        tomllib.TOMLDecodeError,
        KeyError,
        TypeError,
        ValueError,
    ) as err:
        raise ConfigError(f"rig file {path}: cannot read the thrust bounds: {err!r}") from err
