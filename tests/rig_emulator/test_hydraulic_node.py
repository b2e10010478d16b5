"""The rig node on a compressible rig: its gauges report the chamber pressures, which lag the
set-point as the oil's fill rate says (the node itself is unchanged)."""

from __future__ import annotations

import itertools

import pytest

from rig_emulator import hydraulics as hy
from rig_emulator.node import RigNode
from rig_emulator.params import load_rig
from tests.rig_emulator.conftest import Peers


def _pressures(rig: str, mpa: float, steps: int) -> tuple[RigNode, list[float]]:
    node = RigNode(load_rig(rig), start_position_m=0.2)
    peers = Peers(node)
    peers.load(0, 300.0)
    readings = []
    for k in range(steps):
        out = peers.step(k, mpa)
        readings.append(out["RigPressures"]["ThrustPressure"])
    readings.append(peers.sync(steps)["RigPressures"]["ThrustPressure"])
    return node, readings


def test_gauges_read_the_chamber_pressure_which_fills_at_flow_over_capacitance() -> None:
    node, hyd = _pressures("lab-hydraulic", 20.0, 10)
    _ideal_node, ideal = _pressures("lab", 20.0, 10)
    p = node.params
    q, _ = hy.supply_flows_m3_per_s(p.hydraulics, 1)
    cap = hy.thrust_capacitance_m3_per_Pa(p.hydraulics, p.piston_area_m2, 1, 0.2)
    # reading k is the state at t_k; the command of step 0 applies from t_0
    assert ideal[1] == pytest.approx(20.0 * (1 - 2.718281828 ** (-0.08 / 0.03)), abs=0.002)
    # flow-limited fill, Q t / C; the pre-sliding creep (~11 um) takes 2 % of the oil
    assert hyd[1] == pytest.approx(q * 0.08 / cap * 1e-6, rel=0.03)
    assert hyd[1] < 0.25 * ideal[1]
    rising = hyd[1:]
    assert all(b >= a for a, b in itertools.pairwise(rising))
    # the reading is the plant's chamber pressure at the gauge's resolution, not the set-point
    assert hyd[-1] == pytest.approx(node.plant.thrust_pressure_Pa * 1e-6, abs=0.0005)
    assert hyd[-1] < 20.0
