"""The hydraulic lab rig end to end through ``bench run`` and its rerun recording.

Experiment 1 with ``lugre-tuned`` passes, and the chamber pressures lag the command (the oil
fills at Q/C, not the ideal valve's 30 ms) and overshoot their steady value, which is the force
balance of the ideal plant. The built-in ``creep-hydraulic`` (0.05 mm/s) stick-slips with ``pid``
on a plant whose friction falls with speed behind a soft oil column (the boundary of docs/rig.md),
and creeps smoothly on the shipped rig."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from rig_emulator import hydraulics as hy
from rig_emulator.params import load_rig

REPO = Path(__file__).resolve().parents[2]


def _series(rrd: Path, path: str) -> tuple[np.ndarray, np.ndarray]:
    """(step, value) of the scalar logged at ``path``, in step order."""
    steps: list[int] = []
    values: list[float] = []
    for chunk in RrdReader(rrd).store().stream().filter(content=path).to_chunks():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        steps += batch.column(names.index("step")).to_pylist()
        values += [v[0] for v in batch.column(names.index("Scalars:scalars")).to_pylist()]
    order = np.argsort(steps)
    return np.asarray(steps)[order], np.asarray(values)[order]


def _bench_run(scenario: str, controller: str, out: Path) -> tuple[int, Path]:
    """``bench run`` in its own process; (exit code, the verified recording)."""
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "bench", "run", scenario, "--controller", controller]
    cmd += ["--bus", "virtual", "--out", str(out), "--quiet"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode in (0, 1), done.stdout + done.stderr  # a verdict, not an error
    verify = subprocess.run(
        ["rerun", "rrd", "verify", str(out / "run.rrd")], capture_output=True, text=True
    )
    assert verify.returncode == 0, verify.stderr
    return done.returncode, out / "run.rrd"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("exp1-hydraulic")
    text = (REPO / "bench" / "scenario" / "builtin" / "exp1.toml").read_text(encoding="utf-8")
    assert 'rig = "lab"\n' in text
    scenario = folder / "exp1-hydraulic.toml"
    scenario.write_text(text.replace('rig = "lab"\n', 'rig = "lab-hydraulic"\n'))
    code, rrd = _bench_run(str(scenario), "lugre-tuned", folder / "run")
    assert code == 0  # it runs, and the DUT passes
    return rrd


def test_chamber_pressures_lag_the_command_as_the_oil_fills(recording: Path) -> None:
    p = load_rig("lab-hydraulic")
    _, command = _series(recording, "/controller/ThrustCmd/ThrustPressure")
    _, thrust = _series(recording, "/rig/RigPressures/ThrustPressure")
    period_s = 0.08
    # the command leaves the gauge far behind: an ideal valve (30 ms) would be at 93 % in a step
    assert command[1] > 25.0 and thrust[1] < 0.15 * command[1]
    # the chamber fills at (Q - A v) / C <= Q / C: 20 MPa take at least C 20 MPa / Q
    q, _ = hy.supply_flows_m3_per_s(p.hydraulics, 1)
    cap = hy.thrust_capacitance_m3_per_Pa(p.hydraulics, p.piston_area_m2, 1, 0.2)
    rise = np.diff(thrust[:8]) / period_s  # MPa/s, while the command is at its bound
    assert np.all(rise <= 1.02 * q / cap * 1e-6)
    assert rise[0] == pytest.approx(q / cap * 1e-6, rel=0.05)
    t_command = np.argmax(command > 20.0) * period_s
    t_chamber = np.argmax(thrust > 20.0) * period_s
    assert t_chamber - t_command >= cap * 20e6 / q - period_s


def test_chamber_pressures_overshoot_then_settle_at_the_ideal_force_balance(
    recording: Path,
) -> None:
    p = load_rig("lab-hydraulic")
    steps, command = _series(recording, "/controller/ThrustCmd/ThrustPressure")
    _, thrust = _series(recording, "/rig/RigPressures/ThrustPressure")
    _, load = _series(recording, "/rig/RigPressures/LoadPressure")
    t = steps * 0.08
    late = (t >= 20.0) & (t < 30.0)  # sliding at 1 mm/s
    settled = float(np.mean(thrust[late]))
    peak = int(np.argmax(thrust[t < 10.0]))
    # overshoot: the oil keeps filling after the command has turned down
    assert thrust[peak] > 1.3 * settled
    assert command[peak] < command[: peak + 1].max() - 5.0
    # steady state: the ideal plant's force balance, A (p_t - p_l) = friction at 1 mm/s
    balance_N = p.piston_area_m2 * (thrust[late] - load[late]) * 1e6
    assert float(np.mean(balance_N)) == pytest.approx(p.steady_friction_N(1e-3), rel=0.03)
    # the load chamber behind relief valve 13 holds the LoadCmd back-pressure (300 kN)
    assert float(np.mean(load[late])) * 1e6 * p.load_area_m2 == pytest.approx(300e3, rel=0.03)


def _stick_slip(rrd: Path) -> tuple[float, int, float]:
    """After 10 s: share of steps stuck (|v| < 2 um/s), stick-slip cycles, top speed (mm/s)."""
    steps, v = _series(rrd, "/rig/RigTruth/TrueVelocity")
    speed = np.abs(v[steps * 0.08 >= 10.0])
    cycles, stuck = 0, False
    for s in speed:
        if s < 2e-3:
            stuck = True
        elif stuck and s > 10 * 0.05:  # a slip: ten times the set speed
            cycles, stuck = cycles + 1, False
    return float(np.mean(speed < 2e-3)), cycles, float(speed.max())


def test_creep_stick_slips_where_the_friction_falls_behind_a_soft_oil_column(
    tmp_path: Path,
) -> None:
    text = (REPO / "bench" / "scenario" / "builtin" / "creep-hydraulic.toml").read_text(
        encoding="utf-8"
    )
    assert 'rig = "lab-hydraulic"\n' in text
    scenario = tmp_path / "creep-soft.toml"
    scenario.write_text(
        text.replace('rig = "lab-hydraulic"\n', "")
        + '\n[rig]\nname = "lab-hydraulic"\n[rig.perturb]\n'
        + '"friction.sigma2_N_s_per_m" = 0.1\n'  # 5e6: the steady friction falls at 0.05 mm/s
        + '"hydraulics.hose_bulk_modulus_Pa" = 0.2\n'  # air-laden hoses, 0.1 GPa
        + '"hydraulics.thrust_hose_volume_m3" = 6.666666666666667\n'  # 10 L each
        + '"hydraulics.load_hose_volume_m3" = 6.666666666666667\n'
    )
    _code, soft = _bench_run(str(scenario), "pid", tmp_path / "soft")
    stuck, cycles, top = _stick_slip(soft)
    assert stuck > 0.2 and cycles >= 2 and top > 20 * 0.05
    _code, shipped = _bench_run("creep-hydraulic", "pid", tmp_path / "shipped")
    stuck, cycles, top = _stick_slip(shipped)
    assert stuck == 0.0 and cycles == 0 and top < 3 * 0.05
