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
period, 80 ms, late). :meth:`RigFaults.start` makes the mutable runtime (:class:`FaultState`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from protocol.errors import ConfigError
from protocol.files import read_toml
from protocol.tables import array_of_tables, build, check_value, short
from rig_emulator.params import RigParams
from rig_emulator.plant import PlantState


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


@dataclass
class FaultState:
    """The mutable runtime of a :class:`RigFaults` (trigger times, stuck values, random jumps)."""

    faults: RigFaults
    seed: int | None
    rng: np.random.Generator = field(init=False)
    triggered: dict[int, float] = field(default_factory=dict)  # id(fault) -> trigger time
    stuck_value: dict[int, float] = field(default_factory=dict)
    jumps: dict[int, tuple[int, float]] = field(default_factory=dict)  # id -> (n done, offset)
    _params_cache: dict[tuple[Any, ...], RigParams] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def _active(self, fault: Any, t_s: float, x_m: float) -> bool:
        key = id(fault)
        if key not in self.triggered:
            hit = (
                (fault.from_s is None and fault.from_mm is None)
                or (fault.from_s is not None and t_s >= fault.from_s - 1e-12)
                or (fault.from_mm is not None and x_m * 1e3 >= fault.from_mm)
            )
            if not hit:
                return False
            self.triggered[key] = t_s if fault.from_s is None else max(fault.from_s, 0.0)
        return fault.until_s is None or t_s < fault.until_s - 1e-12

    def next_event_s(self, t_s: float, t_next_s: float) -> float:
        """The first time-triggered fault change inside (t_s, t_next_s), else ``t_next_s``."""
        if self.faults.empty:
            return t_next_s
        out = t_next_s
        for group in (self.faults.encoder, self.faults.gauge, self.faults.valve, self.faults.load):
            for f in group:
                for edge in (f.from_s, f.until_s):
                    if edge is not None and t_s + 1e-12 < edge < out:
                        out = edge
        return out

    def plant_inputs(
        self, params: RigParams, plant: PlantState, t_s: float, pressure_Pa: float, load_N: float
    ) -> tuple[RigParams, float, float]:
        """Parameters and valve set-points of the segment starting at ``t_s``, with the faults."""
        if self.faults.empty:
            return params, pressure_Pa, load_N
        x = plant.position_m
        changes: dict[str, float] = {}
        for f in self.faults.valve:
            if not self._active(f, t_s, x):
                self.stuck_value.pop(id(f), None)
                continue
            if f.kind == "lag":
                name = (
                    "thrust_valve_time_constant_s"
                    if f.valve == "thrust"
                    else "load_valve_time_constant_s"
                )
                changes[name] = f.time_constant_s
            elif f.valve == "thrust":
                pressure_Pa = self.stuck_value.setdefault(id(f), plant.thrust_pressure_Pa)
            else:
                held = self.stuck_value.setdefault(id(f), plant.load_pressure_Pa)
                load_N = held * params.load_area_m2
        for lf in self.faults.load:
            if not self._active(lf, t_s, x):
                continue
            extra = lf.force_kN * 1e3
            if lf.kind == "ramp":
                extra *= min(1.0, (t_s - self.triggered[id(lf)]) / lf.ramp_s)
            load_N = max(0.0, load_N + extra)
        for z in self.faults.friction:
            if z.from_mm <= x * 1e3 < z.until_mm:
                changes["coulomb_force_N"] = params.coulomb_force_N * z.coulomb_scale
                changes["stiction_force_N"] = max(
                    params.stiction_force_N * z.stiction_scale, changes["coulomb_force_N"]
                )
                changes["sigma2_N_s_per_m"] = params.sigma2_N_s_per_m * z.viscous_scale
                break
        if changes:
            key = (id(params), *sorted(changes.items()))
            hit = self._params_cache.get(key)
            if hit is None:
                hit = replace(params, **changes)  # type: ignore[arg-type]
                self._params_cache[key] = hit
            params = hit
        return params, pressure_Pa, load_N

    def sensor_view(self, params: RigParams, plant: PlantState) -> tuple[float, float, float]:
        """(position the encoder sees, thrust and load gauge biases in Pa) at ``plant.t_s``."""
        x = plant.position_m
        if self.faults.empty:
            return x, 0.0, 0.0
        t = plant.t_s
        seen = x
        for f in self.faults.encoder:
            key = id(f)
            if not self._active(f, t, x):
                self.stuck_value.pop(key, None)
                continue
            if f.kind == "stuck":
                seen = self.stuck_value.setdefault(key, seen)
            else:
                n_done, offset = self.jumps.get(key, (0, 0.0))
                since = t - self.triggered[key]
                due = 1 + (int(since // f.repeat_s) if f.repeat_s > 0 else 0)
                while n_done < due:
                    step = (
                        f.jump_mm
                        if n_done == 0 or f.repeat_s <= 0
                        else float(self.rng.uniform(-abs(f.jump_mm), abs(f.jump_mm)))
                    )
                    offset += step * 1e-3
                    n_done += 1
                self.jumps[key] = (n_done, offset)
                seen += offset
        biases = {"thrust": 0.0, "load": 0.0}
        for g in self.faults.gauge:
            if self._active(g, t, x):
                drift_MPa = g.drift_MPa_per_s * (t - self.triggered[id(g)])
                biases[g.gauge] += (g.bias_MPa + drift_MPa) * 1e6
        return seen, biases["thrust"], biases["load"]
