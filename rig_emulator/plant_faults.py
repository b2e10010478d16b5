"""Rig-side fault injection for the HIL suite: a frozen :class:`RigFaults`, loaded from TOML.

The file (``--faults FILE``) holds a ``[faults]`` table (the bench writes a scenario's
``[faults.rig]`` there) with arrays of tables; every entry names its trigger by time (``from_s``)
or by position (``from_mm``) and may end (``until_s``)::

    [faults]
    seed = 7                                   # optional; default: the emulator's --seed
    [[faults.encoder]]                         # kind "stuck": reading frozen at its trigger value
    kind = "jump"                              # kind "jump": offset jump_mm; with repeat_s > 0 a
    from_s = 10.0                              #   new seeded random jump in [-jump_mm, jump_mm]
                                               #   every repeat_s
    jump_mm = 0.2
    [[faults.gauge]]                           # bias and drift of a pressure gauge
    gauge = "thrust"                           # "thrust" | "load"
    bias_MPa = 0.5
    drift_MPa_per_s = 0.01
    [[faults.valve]]                           # kind "lag": valve time constant replaced;
    valve = "thrust"                           # kind "stuck": set-point frozen at the pressure
    kind = "lag"                               #   the valve had at the trigger
    time_constant_s = 0.3
    [[faults.load]]                            # extra soil load: "step" or "ramp" (over ramp_s)
    kind = "ramp"
    force_kN = 100.0
    from_mm = 230.0
    ramp_s = 5.0
    [[faults.friction]]                        # friction change along the stroke
    from_mm = 225.0
    until_mm = 240.0
    coulomb_scale = 1.5
    stiction_scale = 1.5

Position triggers and friction zones are evaluated at the start of each plant segment (at most one
period, 80 ms, late). :meth:`RigFaults.start` makes the mutable runtime
(:class:`~rig_emulator.plant_fault_state.FaultState`, what the faults do to the plant's inputs
and the sensors' view); this module is the frozen description and its loader.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError
from protocol.files import read_toml
from protocol.tables import array_of_tables, build, check_value, short
from rig_emulator.plant_fault_state import FaultState


def _check_window(
    origin: str, from_s: float | None, from_mm: float | None, until_s: float | None
) -> None:
    for key, value in (("from_s", from_s), ("from_mm", from_mm), ("until_s", until_s)):
        if value is not None and (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ConfigError(f"{origin}.{key}: expected a finite number, got {value!r}")
    if from_s is not None and from_mm is not None:
        raise ConfigError(f"{origin}: give from_s or from_mm, not both")
    if from_s is not None and from_s < 0:
        raise ConfigError(f"{origin}.from_s: {from_s!r} is outside [0, inf)")
    if until_s is not None and from_s is not None and until_s <= from_s:
        raise ConfigError(f"{origin}.until_s: {until_s!r} must be after from_s = {from_s!r}")


def _number(origin: str, key: str, value: Any, lo: float, hi: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{origin}.{key}: expected a number, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"{origin}.{key}: {value!r} is outside [{lo:g}, {hi:g}]")


def _choice(origin: str, key: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{origin}.{key}: {value!r} is not one of {list(choices)}")


@dataclass(frozen=True)
class EncoderFault:
    kind: str  # "stuck" | "jump"
    from_s: float | None = None
    from_mm: float | None = None
    until_s: float | None = None
    jump_mm: float = 0.0
    repeat_s: float = 0.0

    def __post_init__(self) -> None:
        o = "faults.encoder"
        _choice(o, "kind", self.kind, ("stuck", "jump"))
        _check_window(o, self.from_s, self.from_mm, self.until_s)
        _number(o, "jump_mm", self.jump_mm, -1e4, 1e4)
        _number(o, "repeat_s", self.repeat_s, 0.0, 1e6)


@dataclass(frozen=True)
class GaugeFault:
    gauge: str  # "thrust" | "load"
    bias_MPa: float = 0.0
    drift_MPa_per_s: float = 0.0
    from_s: float | None = None
    from_mm: float | None = None
    until_s: float | None = None

    def __post_init__(self) -> None:
        o = "faults.gauge"
        _choice(o, "gauge", self.gauge, ("thrust", "load"))
        _number(o, "bias_MPa", self.bias_MPa, -40.0, 40.0)
        _number(o, "drift_MPa_per_s", self.drift_MPa_per_s, -10.0, 10.0)
        _check_window(o, self.from_s, self.from_mm, self.until_s)


@dataclass(frozen=True)
class ValveFault:
    valve: str  # "thrust" | "load"
    kind: str  # "lag" | "stuck"
    time_constant_s: float = 0.0
    from_s: float | None = None
    from_mm: float | None = None
    until_s: float | None = None

    def __post_init__(self) -> None:
        o = "faults.valve"
        _choice(o, "valve", self.valve, ("thrust", "load"))
        _choice(o, "kind", self.kind, ("lag", "stuck"))
        _number(o, "time_constant_s", self.time_constant_s, 0.0, 10.0)
        _check_window(o, self.from_s, self.from_mm, self.until_s)


@dataclass(frozen=True)
class LoadFault:
    kind: str  # "step" | "ramp"
    force_kN: float = 0.0
    ramp_s: float = 0.0
    from_s: float | None = None
    from_mm: float | None = None
    until_s: float | None = None

    def __post_init__(self) -> None:
        o = "faults.load"
        _choice(o, "kind", self.kind, ("step", "ramp"))
        _number(o, "force_kN", self.force_kN, -1e5, 1e5)
        _number(o, "ramp_s", self.ramp_s, 0.0, 1e6)
        if self.kind == "ramp" and self.ramp_s <= 0.0:
            raise ConfigError(f"{o}.ramp_s: a ramp needs ramp_s > 0, got {self.ramp_s!r}")
        _check_window(o, self.from_s, self.from_mm, self.until_s)


@dataclass(frozen=True)
class FrictionZone:
    from_mm: float
    until_mm: float = math.inf
    coulomb_scale: float = 1.0
    stiction_scale: float = 1.0
    viscous_scale: float = 1.0

    def __post_init__(self) -> None:
        o = "faults.friction"
        _number(o, "from_mm", self.from_mm, -4e4, 4e4)
        if not self.until_mm > self.from_mm:
            raise ConfigError(f"{o}.until_mm: {self.until_mm!r} must exceed from_mm")
        for key in ("coulomb_scale", "stiction_scale", "viscous_scale"):
            _number(o, key, getattr(self, key), 0.01, 100.0)


_TABLES: dict[str, type] = {
    "encoder": EncoderFault,
    "gauge": GaugeFault,
    "valve": ValveFault,
    "load": LoadFault,
    "friction": FrictionZone,
}


@dataclass(frozen=True)
class RigFaults:
    """Every rig-side fault of a run (empty: a healthy rig)."""

    seed: int | None = None
    encoder: tuple[EncoderFault, ...] = ()
    gauge: tuple[GaugeFault, ...] = ()
    valve: tuple[ValveFault, ...] = ()
    load: tuple[LoadFault, ...] = ()
    friction: tuple[FrictionZone, ...] = ()

    @property
    def empty(self) -> bool:
        return not (self.encoder or self.gauge or self.valve or self.load or self.friction)

    def start(self, seed: int | None) -> FaultState:
        """The runtime of these faults (seeded with ``self.seed``, else ``seed``)."""
        return FaultState(self, self.seed if self.seed is not None else seed)


def parse_faults(data: dict[str, Any], origin: str = "faults") -> RigFaults:
    """:class:`RigFaults` from the parsed TOML of a faults file (``[faults]`` or its content).

    :raises ConfigError: unknown table or key, bad value (named).
    """
    table = data.get("faults", data) if isinstance(data, dict) else data
    if isinstance(table, dict) and "rig" in table and isinstance(table["rig"], dict):
        table = table["rig"]
    if not isinstance(table, dict):
        raise ConfigError(f"{origin}: faults: {short(table)} is not a table")
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key == "seed":
            try:
                kwargs["seed"] = check_value(value, (int,), "faults.seed")
            except ConfigError as err:
                raise ConfigError(f"{origin}: {err}") from None
            continue
        if key in ("bus",):
            continue  # the bus faults belong to protocol/bus_faults.py
        if key not in _TABLES:
            raise ConfigError(f"{origin}: faults.{key}: unknown; valid: seed, {', '.join(_TABLES)}")
        try:
            items = array_of_tables(value, f"faults.{key}")
            kwargs[key] = tuple(build(_TABLES[key], item, f"faults.{key}") for item in items)
        except ConfigError as err:
            raise ConfigError(f"{origin}: {err}") from None
    return RigFaults(**kwargs)


def load_faults(path: str | Path) -> RigFaults:
    """Read ``path`` (TOML) into :class:`RigFaults`; :class:`ConfigError` names the bad key."""
    return parse_faults(read_toml(path, "rig faults"), str(path))
