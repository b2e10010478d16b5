"""What the rig's faults do while a run goes: the mutable runtime of a
:class:`~rig_emulator.plant_faults.RigFaults`.

It keeps when each fault triggered (by time or by position), the values a stuck encoder or valve
froze at and the seeded random encoder jumps; per plant segment it gives the parameters and valve
set-points with the faults applied (:meth:`FaultState.plant_inputs`) and what the sensors see
(:meth:`FaultState.sensor_view`). No I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from rig_emulator.params import RigParams
from rig_emulator.plant import PlantState

if TYPE_CHECKING:
    from rig_emulator.plant_faults import RigFaults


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
