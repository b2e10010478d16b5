"""Bad gains, parameters and configs fail with a clear ConfigError that names the culprit."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from controller import paper
from controller.api import PlantSpec
from controller.baseline import BaselineLaw, BaselineParams
from controller.config import load_config, parse_config
from controller.estimators import AlphaBeta, Kalman, make_estimator
from controller.lugre import LuGreLaw, LuGreParams
from controller.pid import PidParams
from controller.registry import build_loop, resolve
from controller.trajectory import TrajectoryParams
from protocol.errors import ConfigError

LAB = PlantSpec(970.0, 0.0, 801.6e3, 0.08, viscous_N_s_per_m=5.02e7)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mass_kg": 0.0}, "mass_kg"),
        ({"mass_kg": -970.0}, "mass_kg"),
        ({"thrust_min_N": 900e3}, "inverted bounds"),
        ({"thrust_max_N": -1.0}, "thrust_max_N"),
        ({"period_s": 0.0}, "period_s"),
        ({"mass_kg": math.nan}, "mass_kg"),
    ],
)
def test_plant_spec_rejects(kwargs: dict, match: str) -> None:
    base = {"mass_kg": 970.0, "thrust_min_N": 0.0, "thrust_max_N": 801.6e3, "period_s": 0.08}
    with pytest.raises(ConfigError, match=match):
        PlantSpec(**{**base, **kwargs})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k1_per_s": -1.0}, "k1_per_s"),
        ({"k2_per_s": 0.0}, "k2_per_s"),
        ({"gain_F_N_per_m": -5.0}, "gain_F_N_per_m"),
        ({"gain_z": -0.1}, "gain_z"),
        ({"stiction_N": 1e6, "coulomb_N": 2e6}, "stiction_N"),
        ({"J1_min_N_per_m": 5e9, "J1_max_N_per_m": 1e9}, "inverted bounds"),
        ({"F_min_N": 10.0, "F_max_N": 1.0}, "inverted bounds"),
        ({"sigma0_N_per_m": 0.0}, "sigma0_N_per_m"),
        ({"F0_N": math.inf}, "F0_N"),
        ({"freeze_on_saturation": "yes"}, "freeze_on_saturation"),
        ({"limits": 0}, "limits"),
        ({"feedback_mass_kg": -1.0}, "feedback_mass_kg"),
    ],
)
def test_lugre_params_reject(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        LuGreParams(**kwargs)


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: LuGreLaw(LAB, LuGreParams(J2_min_N_s_per_m=5e7, J2_max_N_s_per_m=6e7)), "J2"),
        (lambda: BaselineLaw(LAB, BaselineParams(b_min_N_s_per_m=5e7, b_max_N_s_per_m=6e7)), "b"),
    ],
)
def test_a_viscous_box_outside_the_stable_box_is_refused_in_one_line(
    make: Callable[[], object], name: str
) -> None:
    with pytest.raises(ConfigError) as info:
        make()
    text = str(info.value)
    assert "\n" not in text
    head = f"{name} box [50000000.0, 60000000.0] N*s/m lies outside the stable box ["
    assert text.startswith(head)
    assert "= m(k1+k2) -+ " in text


def test_lugre_rejects_a_load_box_above_the_thrust_bound() -> None:
    with pytest.raises(ConfigError, match="F_min_N"):
        LuGreLaw(LAB, LuGreParams(F_min_N=1e6))


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"lambda1": 1000.0}, "lambda1-lambda4"),
        ({"lambda1": 1.0, "lambda2": 1.0, "lambda3": 1.0, "lambda4": -1.0}, "lambda4"),
        (
            {"lambda1": 1.0, "lambda2": 1.0, "lambda3": 1.0, "lambda4": 1.0, "gain_z": 1.0},
            "not both",
        ),
        ({"k3_per_s": 1.0}, "unknown parameter 'k3_per_s'"),
        ({"viscous_match": "yes"}, "viscous_match"),
        ({"reading": "lambda*m"}, "reading = 'lambda\\*m' is not one of printed"),
        (
            {
                "lambda1": 1.0,
                "lambda2": 1.0,
                "lambda3": 1.0,
                "lambda4": 1.0,
                "feedback_mass_kg": 1.0,
            },
            "not both",
        ),
    ],
)
def test_lugre_tables_reject(table: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        LuGreLaw.from_config(LAB, table)


def test_viscous_match_needs_the_datasheet() -> None:
    bare = PlantSpec(970.0, 0.0, 801.6e3, 0.08)
    with pytest.raises(ConfigError, match="viscous_N_s_per_m"):
        LuGreLaw.from_config(bare, {"viscous_match": True})
    with pytest.raises(ConfigError, match="datasheet"):
        LuGreLaw.from_config(bare, {"datasheet": True})


@pytest.mark.parametrize(
    ("reading", "g_f", "g_j", "m_fb"),
    [
        ("printed", 1000 / 970, 1000 / 970, 970.0),
        ("lambda-m-si", 1000 * 970, 1000 * 970, 970.0),
        ("lambda-m-mm", 1000 * 970 * 1e3, 1000 * 970 * 1e9, 970.0),
        ("errors-in-mm", 1000 * 1e3, 1000 * 1e9, 970.0 / 1e-3),
    ],
)
def test_each_reading_gives_its_documented_gains(reading, g_f, g_j, m_fb) -> None:
    law = LuGreLaw.from_config(
        LAB,
        {
            "reading": reading,
            "lambda1": 1000.0,
            "lambda2": 1000.0,
            "lambda3": 1000.0,
            "lambda4": 200.0,
        },
    )
    p = law.params
    assert (p.gain_F_N_per_m, p.gain_J1_N_per_m3, p.gain_J2_N_s2_per_m3) == pytest.approx(
        (g_f, g_j, g_j)
    )
    assert p.gain_z == pytest.approx(200 / 970)
    assert law.feedback_mass_kg == pytest.approx(m_fb)
    b = BaselineLaw.from_config(LAB, {"reading": reading, "lambda5": 1000.0, "lambda6": 1000.0})
    assert (b.params.gain_F2_N_per_m, b.params.gain_b_N_s2_per_m3) == pytest.approx((g_f, g_j))
    assert b.feedback_mass_kg == pytest.approx(m_fb)


def test_paper_lambdas_become_the_documented_gains() -> None:
    law = LuGreLaw.from_config(
        LAB, {"lambda1": 1000.0, "lambda2": 1000.0, "lambda3": 1000.0, "lambda4": 200.0}
    )
    assert law.params.gain_F_N_per_m == pytest.approx(1000 * 970 * 1e3)
    assert law.params.gain_J1_N_per_m3 == pytest.approx(1000 * 970 * 1e9)
    assert law.params.gain_J2_N_s2_per_m3 == pytest.approx(1000 * 970 * 1e9)
    assert law.params.gain_z == pytest.approx(200 / 970)
    b = BaselineLaw.from_config(LAB, {"lambda5": 1000.0, "lambda6": 1000.0})
    assert b.params.gain_F2_N_per_m == pytest.approx(
        paper.baseline_gains(970, 1000, 1000)["gain_F2_N_per_m"]
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gain_F2_N_per_m": -1.0}, "gain_F2_N_per_m"),
        ({"F2_min_N": 5.0, "F2_max_N": 1.0}, "inverted bounds"),
        ({"k1_per_s": 0.0}, "k1_per_s"),
    ],
)
def test_baseline_params_reject(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        BaselineParams(**kwargs)


def test_baseline_table_needs_both_lambdas() -> None:
    with pytest.raises(ConfigError, match="lambda5 and lambda6"):
        BaselineLaw.from_config(LAB, {"lambda5": 1.0})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kp_N_per_m": -1.0}, "kp_N_per_m"),
        ({"ki_N_per_m_s": math.nan}, "ki_N_per_m_s"),
        ({"bias_N": math.inf}, "bias_N"),
    ],
)
def test_pid_params_reject(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        PidParams(**kwargs)


def test_estimators_reject_bad_parameters() -> None:
    with pytest.raises(ConfigError, match="stable region"):
        AlphaBeta(alpha=0.9, beta=2.5)
    with pytest.raises(ConfigError, match="acceleration_std"):
        Kalman(acceleration_std_m_per_s2=0.0)
    with pytest.raises(ConfigError, match="unknown; valid"):
        make_estimator("median")
    with pytest.raises(ConfigError, match="no parameter 'gain'"):
        make_estimator({"estimator": "kalman", "gain": 1.0})
    with pytest.raises(ConfigError, match="speed_ramp_s"):
        TrajectoryParams(speed_ramp_s=-1.0)


CONFIG = """
[plant]
name = "x"
mass_kg = 970.0
piston_diameter_m = 0.18
cylinder_groups = [1]
group_mask = 1
thrust_pressure_max_Pa = 31.5e6
period_s = 0.08
encoder_resolution_m = 5e-6
{extra}
"""


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ("colour = 1", "unknown key plant.colour"),
        ("[controller]", r"unknown section \[controller\]"),
        ("[trajectory]\nramp = 1", "unknown key trajectory.ramp"),
        ("thrust_min_N = 1e9", "inverted bounds"),
    ],
)
def test_config_files_reject(extra: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_config(CONFIG.format(extra=extra), "cfg.toml")


def test_config_rejects_bad_mask_and_pressure() -> None:
    bad_mask = CONFIG.format(extra="").replace("group_mask = 1", "group_mask = 2")
    with pytest.raises(ConfigError, match="group_mask"):
        parse_config(bad_mask)
    bad_p = CONFIG.format(extra="").replace("31.5e6", "45e6")
    with pytest.raises(ConfigError, match="40 MPa"):
        parse_config(bad_p)
    zero_mass = CONFIG.format(extra="").replace("mass_kg = 970.0", "mass_kg = 0.0")
    with pytest.raises(ConfigError, match="mass_kg"):
        parse_config(zero_mass)
    with pytest.raises(ConfigError, match=r"missing key plant\.period_s"):
        parse_config(CONFIG.format(extra="").replace("period_s = 0.08", ""))


def test_bad_gains_in_a_law_table_name_the_file_and_the_law() -> None:
    cfg = parse_config(CONFIG.format(extra="[laws.lugre]\nk1_per_s = -2.0"), "cfg.toml")
    with pytest.raises(ConfigError, match=r"law 'lugre' on cfg.toml: k1_per_s"):
        build_loop("lugre", cfg)
    with pytest.raises(ConfigError, match=r"has no \[laws.pid\]"):
        build_loop("pid", cfg)


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("nope", "expected one of"),
        ("no_such_module_x:Law", "cannot import"),
        ("controller.api:Missing", "has no 'Missing'"),
        ("controller.api:Measurement", "lacks from_config"),
    ],
)
def test_unknown_or_incomplete_user_laws(spec: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        resolve(spec)


def test_shipped_configs_load_and_agree_with_the_paper() -> None:
    lab, machine = load_config("lab"), load_config("machine")
    assert lab.thrust_max_N == pytest.approx(31.5e6 * math.pi * 0.09**2)
    assert lab.group_mask == 1 and machine.group_mask == 15
    assert machine.driven_cylinders == 16
    for cfg in (lab, machine):
        for law in ("lugre", "lugre-tuned", "lugre-limited", "baseline", "baseline-limited", "pid"):
            build_loop(law, cfg)
    assert build_loop("lugre", lab).law.params.J10_N_per_m == 4e9  # "J1 was set to 4e6" N/mm


@pytest.mark.parametrize("rig", ["lab", "machine"])
def test_the_emulators_rig_file_is_refused_as_a_datasheet(rig: str) -> None:
    """No truth for the DUT: the controller takes its own datasheet, never the emulator's file."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "rig_emulator" / "rigs" / f"{rig}.toml"
    with pytest.raises(ConfigError, match="is the emulator's rig file, not a controller datasheet"):
        load_config(str(path))


@pytest.mark.parametrize("rig", ["lab", "machine"])
def test_the_shipped_datasheets_are_not_the_emulators_values(rig: str) -> None:
    """The shipped datasheets are round nominal values: close to the emulated rig, not equal."""
    from rig_emulator.params import load_rig

    emulated, shipped = load_rig(rig), load_config(rig)
    assert shipped.mass_kg == pytest.approx(emulated.mass_kg, rel=0.3)
    pairs = {
        "sigma0_N_per_m": emulated.sigma0_N_per_m,
        "coulomb_N": emulated.coulomb_force_N,
        "stiction_N": emulated.stiction_force_N,
        "stribeck_m_per_s": emulated.stribeck_velocity_m_per_s,
    }
    differ = 0
    for key, true_value in pairs.items():
        ratio = getattr(shipped, key) / true_value
        assert 0.7 <= ratio <= 1.4, key  # a datasheet, not a guess
        differ += ratio != pytest.approx(1.0)
    assert differ >= 3  # the controller is not handed the emulator's values


def test_gains_and_velocity_can_be_overridden(tmp_path) -> None:
    from controller.estimators import Kalman
    from controller.registry import read_gains

    gains = tmp_path / "g.toml"
    gains.write_text('kp_N_per_m = 1e7\nki_N_per_m_s = 0.0\nvelocity = "alpha-beta"\n')
    loop = build_loop("pid", load_config("lab"), gains=read_gains(gains))
    assert loop.law.params.kp_N_per_m == 1e7 and isinstance(loop.estimator, AlphaBeta)
    loop = build_loop("pid", load_config("lab"), gains=read_gains(gains), velocity="kalman")
    assert isinstance(loop.estimator, Kalman)
    bad = tmp_path / "bad.toml"
    bad.write_text("kp = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_gains(bad)
