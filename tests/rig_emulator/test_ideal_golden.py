"""The ideal plant stays bit for bit what it was before the hydraulic model existed.

``golden/ideal_plant.npz`` holds trajectories recorded with the ideal plant before the
``[hydraulics]`` section was added (``python benchmarks/plant_golden.py ideal`` writes the same
cases; regenerate only for a deliberate change of the ideal plant): the lab and machine 60 s
benchmark runs, the lab rig against both end stops and the SafeStop lock with odd intervals, the
machine with changing group masks and a clamped set-point, and underdamped friction. Every state
field must be *equal*, not close.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rig_emulator.params import RigParams, load_rig
from rig_emulator.plant import PlantState, advance, initial_state

GOLDEN = Path(__file__).resolve().parent / "golden" / "ideal_plant.npz"


def _row(s: PlantState) -> tuple[float, ...]:
    return (
        s.t_s,
        s.position_m,
        s.velocity_m_per_s,
        s.bristle_m,
        s.thrust_pressure_Pa,
        s.load_pressure_Pa,
        float(s.group_mask),
        float(s.end_stop),
        s.step_hint_s,
    )


def _params(case: str) -> RigParams:
    if case == "lab_underdamped":
        return dataclasses.replace(
            load_rig("lab"),
            sigma1_N_s_per_m=1e4,
            sigma2_N_s_per_m=2e6,
            thrust_valve_time_constant_s=0.0,
        )
    return load_rig(case.split("_")[0])


def run_case(case: str, commands: np.ndarray, x0: float) -> np.ndarray:
    """The plant's states over ``commands`` rows (set-point Pa, load N, mask, lock m or NaN, dt)."""
    p = _params(case)
    s = initial_state(p, x0)
    rows = [_row(s)]
    for pset, load, mask, lock, dt in commands.tolist():
        s = advance(
            p,
            s,
            thrust_pressure_setpoint_Pa=pset,
            load_force_N=load,
            group_mask=int(mask),
            dt_s=dt,
            retract_lock_m=None if lock != lock else lock,
        )
        rows.append(_row(s))
    return np.array(rows)


CASES = ("lab_60s", "machine_60s", "lab_stops", "machine_groups", "lab_underdamped")


@pytest.mark.parametrize("case", CASES)
def test_ideal_plant_is_bit_for_bit_the_recorded_one(case: str) -> None:
    golden = np.load(GOLDEN)
    states = run_case(case, golden[f"{case}_commands"], float(golden[f"{case}_x0"]))
    expected = golden[f"{case}_states"]
    assert states.shape == expected.shape
    diff = np.argwhere(states != expected)
    assert diff.size == 0, f"{case}: first difference at row/column {diff[0].tolist()}"


def test_the_golden_cases_cover_stops_masks_and_motion() -> None:
    golden = np.load(GOLDEN)
    assert set(np.unique(golden["lab_stops_states"][:, 7])) == {-1.0, 0.0, 1.0}
    assert len(set(golden["machine_groups_commands"][:, 2])) == 3
    assert np.max(golden["lab_60s_states"][:, 2]) > 0.9e-3
