"""Rig parameter files: the unit reading of Table 2, the shipped sets, and rejected files."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from rig_emulator.params import RIGS_DIR, load_rig, parse_rig


def test_machine_unit_reading_gives_a_0_12_mm_bristle() -> None:
    p = load_rig("machine")
    # Table 2 read in mm: sigma0 = 5e7 N/mm -> F_C / sigma0 = 6e6 / 5e10 m = 0.12 mm (not 120 mm)
    assert p.sigma0_N_per_m == 5e10
    assert p.bristle_deflection_m == pytest.approx(0.12e-3, rel=1e-12)
    assert p.sigma1_N_s_per_m == 2e5
    assert p.sigma2_N_s_per_m == 8e9
    assert p.stribeck_velocity_m_per_s == pytest.approx(0.3e-3)
    assert (p.mass_kg, p.coulomb_force_N, p.stiction_force_N) == (3e5, 6e6, 8e6)
    # stiff: m / (sigma1 + sigma2) ~ 40 us against the 80 ms period
    assert p.mass_kg / (p.sigma1_N_s_per_m + p.sigma2_N_s_per_m) == pytest.approx(37.5e-6, rel=1e-3)


def test_machine_has_16_cylinders_in_groups_3_4_4_5_and_thrust_enough_for_table_2() -> None:
    p = load_rig("machine")
    assert p.cylinder_groups == (3, 4, 4, 5)
    assert p.cylinders_in(0b0001) == 3 and p.cylinders_in(0b1000) == 5
    assert p.cylinders_in(0b1111) == 16
    # steady advance at 1 mm/s against F = 5e6 N (simulation 3) fits below the relief maximum
    needed = 5e6 + p.steady_friction_N(1e-3)
    assert needed < 0.8 * p.thrust_force_max_N


def test_lab_rig_matches_section_5_and_steady_thrust_is_well_inside_the_gauges() -> None:
    p = load_rig("lab")
    assert p.mass_kg == 970.0
    assert p.piston_diameter_m == 0.180
    assert p.sigma0_N_per_m == 4e9  # J1 = 4e6 N/mm
    assert p.encoder_resolution_m == 5e-6
    assert p.pressure_gauge_max_Pa == 40e6
    assert p.load_area_m2 == pytest.approx(math.pi / 4 * 0.18**2)
    pressure = (300e3 + p.steady_friction_N(1e-3)) / p.piston_area_m2
    assert 5e6 < pressure < 0.5 * p.pressure_gauge_max_Pa
    # friction smaller than the machine's relative to the load ("not as large")
    m = load_rig("machine")
    assert p.steady_friction_N(1e-3) / 300e3 < m.steady_friction_N(1e-3) / 4e6
    # the steady friction rises with speed (sigma2 above the steepest Stribeck slope)
    speeds = [i * 1e-5 for i in range(1, 300)]
    forces = [p.steady_friction_N(v) for v in speeds]
    assert all(b > a for a, b in itertools.pairwise(forces))


def _lab_text() -> str:
    return (RIGS_DIR / "lab.toml").read_text()


def test_a_path_to_a_toml_file_loads(tmp_path: Path) -> None:
    f = tmp_path / "mine.toml"
    f.write_text(_lab_text().replace('name = "lab"', 'name = "mine"'))
    assert load_rig(str(f)).name == "mine"


def test_typo_key_is_rejected_with_key_and_line() -> None:
    text = _lab_text().replace("mass_kg = 970.0", "mas_kg = 970.0")
    line = next(i for i, s in enumerate(text.splitlines(), 1) if s.startswith("mas_kg"))
    with pytest.raises(ConfigError, match=rf":{line}: unknown key rig\.mas_kg"):
        parse_rig(text)


def _line(text: str, start: str, after: str = "") -> int:
    """The number of the first line starting with ``start`` after the line ``after``."""
    lines = text.splitlines()
    first = lines.index(after) if after else 0
    return next(i for i, s in enumerate(lines, 1) if i > first and s.startswith(start))


def test_errors_name_the_line_in_the_keys_own_section() -> None:
    text = _lab_text().replace("[load]", '[load]\nname = "x"', 1)  # name is a key of [rig] only
    with pytest.raises(
        ConfigError, match=rf"^<string>:{_line(text, 'name', '[load]')}: unknown key"
    ):
        parse_rig(text)
    text = _lab_text().replace("[sensors]", "colour = 3\n[sensors]", 1)
    with pytest.raises(ConfigError, match=rf"^<string>:{_line(text, 'colour')}: unknown key"):
        parse_rig(text)
    text = _lab_text() + "\n[paint]\ncolour = 3\n"
    with pytest.raises(ConfigError, match=rf"^<string>:{_line(text, '[paint]')}: unknown section"):
        parse_rig(text)
    text = _lab_text().replace("piston_diameter_m = ", "piston_diameter_m = -", 1)
    with pytest.raises(
        ConfigError, match=rf"^<string>:{_line(text, 'piston_diameter_m')}: piston_diameter_m: "
    ):
        parse_rig(text)


def test_missing_key_is_rejected_by_name() -> None:
    text = "\n".join(s for s in _lab_text().splitlines() if not s.startswith("sigma1_N_s_per_m"))
    with pytest.raises(ConfigError, match=r"missing key friction\.sigma1_N_s_per_m"):
        parse_rig(text)


def test_negative_mass_is_rejected_with_key_range_and_line() -> None:
    text = _lab_text().replace("mass_kg = 970.0", "mass_kg = -970.0")
    with pytest.raises(ConfigError, match=r":\d+: mass_kg: -970\.0 is outside the valid range"):
        parse_rig(text)


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("stiction_force_N = 60.0e3", "stiction_force_N = 40.0e3", "stiction_force_N"),
        ("cylinder_groups = [1]", "cylinder_groups = [1, 1, 1, 1, 1]", "cylinder_groups"),
        ('name = "lab"', "name = 3", "name"),
        (
            "thrust_pressure_max_Pa = 31.5e6",
            "thrust_pressure_max_Pa = 45e6",
            "thrust_pressure_max_Pa",
        ),
        ("start_position_m = 0.1995", "start_position_m = 0.9", "start_position_m"),
        ("mass_kg = 970.0", 'mass_kg = "heavy"', "mass_kg"),
    ],
)
def test_bad_values_name_their_key(old: str, new: str, key: str) -> None:
    text = _lab_text()
    assert old in text
    with pytest.raises(ConfigError, match=key):
        parse_rig(text.replace(old, new))


def test_unknown_rig_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ConfigError, match=r"lab, lab-hydraulic, machine, machine-hydraulic"):
        load_rig("moon")


def test_not_toml_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_rig("[rig\nmass_kg = 1")
