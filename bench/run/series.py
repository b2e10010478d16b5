"""The per-step series of a run, from what the bench measured: ``series.npz`` in the run folder.

Columns (one row per step 0..last, NaN where a frame was lost):

``step``, ``t_s``, ``reference_mm`` (r(t_k), :mod:`bench.scenario.reference`), ``position_mm`` (the
encoder), ``error_mm`` (= position_mm - reference_mm), ``command_pressure_MPa`` and ``thrust_kN``
(the ``ThrustCmd`` the controller sent for step k, its force on the driven cylinders; NaN when
disabled), ``saturation`` (0 inside, 1 lower, 2 upper bound of the rig), ``thrust_pressure_MPa``
(the rig's gauge), ``load_kN`` (the bench's soil load), ``dut_desired_mm`` (what the controller
reports as its trajectory: compared, never judged), ``command_latency_ms``, ``sync_jitter_ms``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from bench.record.columns import StepColumn
from bench.run.evidence import StepData
from bench.scenario.load import Scenario
from bench.scenario.rigfile import RigBounds

SERIES_FILE = "series.npz"


def _column(values: Mapping[int, float], n: int) -> np.ndarray:
    if isinstance(values, StepColumn):
        return values.array(n - 1)
    out = np.full(n, np.nan)
    for k, v in values.items():
        if 0 <= k < n:
            out[k] = v
    return out


def build(
    scenario: Scenario,
    data: StepData,
    bounds: RigBounds,
    last_step: int,
    latency_ms: Mapping[int, float],
    jitter_ms: Mapping[int, float],
) -> dict[str, np.ndarray]:
    """Every column for steps 0..``last_step``."""
    n = max(last_step, 0) + 1
    steps = np.arange(n)
    t = steps * scenario.period_s
    reference = np.array([scenario.reference_mm(x) for x in t])
    position = _column(data.position_mm, n)
    pressure = {k: p for k, (enable, p, _) in data.command.items() if enable}
    thrust = {
        k: bounds.thrust_kN(p, int(mask)) for k, (enable, p, mask) in data.command.items() if enable
    }
    saturation = {k: float(bounds.saturation(p)) for k, p in pressure.items()}
    return {
        "step": steps,
        "t_s": t,
        "reference_mm": reference,
        "position_mm": position,
        "error_mm": position - reference,
        "command_pressure_MPa": _column(pressure, n),
        "thrust_kN": _column(thrust, n),
        "saturation": _column(saturation, n),
        "thrust_pressure_MPa": _column(data.gauge_thrust_MPa, n),
        "load_kN": _column(data.load_kN, n),
        "dut_desired_mm": _column(data.dut_desired_mm, n),
        "command_latency_ms": _column(latency_ms, n),
        "sync_jitter_ms": _column(jitter_ms, n),
    }


def write(folder: Path, series: dict[str, np.ndarray]) -> Path:
    path = Path(folder) / SERIES_FILE
    np.savez(path, **series)  # type: ignore[arg-type]
    return path


def load_series(run_dir: Path) -> dict[str, np.ndarray]:
    """The columns of a run folder's ``series.npz``."""
    with np.load(Path(run_dir) / SERIES_FILE) as data:
        return {key: data[key] for key in data.files}
