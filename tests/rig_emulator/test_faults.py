"""Rig-side fault injection: the file format, and each fault's effect through RigNode."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from rig_emulator.node import RigNode
from rig_emulator.params import load_rig
from rig_emulator.plant_faults import load_faults, parse_faults

from .conftest import Peers

LAB = load_rig("lab")


def _run(
    faults_toml: str, tmp_path: Path, steps: int = 40, mpa: float = 16.0, seed: int = 1
) -> list[dict]:
    f = tmp_path / "faults.toml"
    f.write_text(faults_toml)
    peers = Peers(RigNode(LAB, start_position_m=0.2, faults=load_faults(f), seed=seed))
    peers.load(0, 300.0)
    outs = []
    for k in range(steps):
        outs.append(peers.step(k, mpa))
    return outs


def test_file_format_and_errors_name_the_key(tmp_path: Path) -> None:
    faults = parse_faults(
        {
            "faults": {
                "seed": 3,
                "encoder": [{"kind": "stuck", "from_s": 1.0}],
                "friction": [{"from_mm": 200.0, "coulomb_scale": 2.0}],
            }
        }
    )
    assert faults.seed == 3 and faults.encoder[0].kind == "stuck"
    assert parse_faults({}).empty
    with pytest.raises(ConfigError, match=r"faults\.encoder\.when_s: unknown key"):
        parse_faults({"faults": {"encoder": [{"kind": "stuck", "when_s": 1.0}]}})
    with pytest.raises(ConfigError, match=r"faults\.valve\.kind: 'broken'"):
        parse_faults({"faults": {"valve": [{"valve": "thrust", "kind": "broken"}]}})
    with pytest.raises(ConfigError, match=r"faults\.quake: unknown"):
        parse_faults({"faults": {"quake": []}})
    with pytest.raises(ConfigError, match="from_s or from_mm, not both"):
        parse_faults({"faults": {"load": [{"kind": "step", "from_s": 1.0, "from_mm": 2.0}]}})
    bad = tmp_path / "bad.toml"
    bad.write_text("[faults\n")
    with pytest.raises(ConfigError, match=r"rig faults .*: not valid TOML"):
        load_faults(bad)


def test_encoder_stuck_freezes_the_reading_not_the_plant(tmp_path: Path) -> None:
    outs = _run(
        '[faults]\n[[faults.encoder]]\nkind = "stuck"\nfrom_s = 1.0\nuntil_s = 2.0\n', tmp_path
    )
    enc = [o["RigFeedback"]["EncoderPosition"] for o in outs]
    true = [o["RigTruth.Motion"]["TruePosition"] for o in outs]
    stuck = enc[13:25]  # t = 1.04 .. 1.92 s
    assert len(set(stuck)) == 1
    assert true[24] > true[13] + 0.05  # the plant moved on
    assert enc[26] == pytest.approx(true[26], abs=0.0026)  # released after 2 s


def test_encoder_jump_offsets_the_reading(tmp_path: Path) -> None:
    outs = _run(
        '[faults]\n[[faults.encoder]]\nkind = "jump"\nfrom_s = 1.0\njump_mm = 0.5\n', tmp_path
    )
    o = outs[30]
    assert o["RigFeedback"]["EncoderPosition"] - o["RigTruth.Motion"][
        "TruePosition"
    ] == pytest.approx(0.5, abs=0.003)


def test_repeated_random_jumps_are_seeded(tmp_path: Path) -> None:
    text = (
        '[faults]\n[[faults.encoder]]\nkind = "jump"\nfrom_s = 0.5\njump_mm = 0.2\nrepeat_s = 0.4\n'
    )
    a = [o["RigFeedback"]["EncoderPosition"] for o in _run(text, tmp_path, seed=4)]
    b = [o["RigFeedback"]["EncoderPosition"] for o in _run(text, tmp_path, seed=4)]
    c = [o["RigFeedback"]["EncoderPosition"] for o in _run(text, tmp_path, seed=5)]
    assert a == b and a != c


def test_gauge_bias_and_drift(tmp_path: Path) -> None:
    outs = _run(
        '[faults]\n[[faults.gauge]]\ngauge = "thrust"\nbias_MPa = 0.5\n'
        "drift_MPa_per_s = 0.1\nfrom_s = 1.0\n",
        tmp_path,
    )
    p = outs[35]["RigPressures"]["ThrustPressure"]  # t = 2.8 s: 16 + 0.5 + 0.18
    assert p == pytest.approx(16.68, abs=0.003)
    assert outs[5]["RigPressures"]["ThrustPressure"] < 16.01


def test_stuck_thrust_valve_ignores_new_set_points(tmp_path: Path) -> None:
    outs = _run(
        '[faults]\n[[faults.valve]]\nvalve = "thrust"\nkind = "stuck"\nfrom_s = 0.0\n', tmp_path
    )
    assert all(o["RigPressures"]["ThrustPressure"] == 0.0 for o in outs)


def test_load_step_and_friction_zone_slow_the_advance(tmp_path: Path) -> None:
    base = _run("[faults]\n", tmp_path)
    step = _run(
        '[faults]\n[[faults.load]]\nkind = "step"\nforce_kN = 50.0\nfrom_s = 1.0\n', tmp_path
    )
    zone = _run(
        "[faults]\n[[faults.friction]]\nfrom_mm = 200.2\ncoulomb_scale = 1.8\n"
        "stiction_scale = 1.8\n",
        tmp_path,
    )
    x = lambda outs: outs[-1]["RigTruth.Motion"]["TruePosition"]  # noqa: E731
    assert step[-1]["RigTruth.Forces"]["LoadForce"] == pytest.approx(350.0, abs=0.5)
    assert x(step) < x(base) - 0.1
    assert x(zone) < x(base) - 0.1
    v = lambda outs: outs[-1]["RigTruth.Motion"]["TrueVelocity"]  # noqa: E731
    # same net force, 1.8x F_C and F_S: the steady speed of the scaled friction curve
    scaled = dataclasses.replace(
        LAB, coulomb_force_N=1.8 * LAB.coulomb_force_N, stiction_force_N=1.8 * LAB.stiction_force_N
    )
    net = 16e6 * LAB.piston_area_m2 - 300e3
    lo, hi = 0.0, 10e-3
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if scaled.steady_friction_N(mid) < net else (lo, mid)
    assert v(zone) == pytest.approx(lo * 1e3, abs=0.002)
    assert v(zone) < v(base) - 0.5
