"""Plant perturbation: factors on dotted keys of the rig file, from a scenario's [rig.perturb]."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from bench.scenario.load import ScenarioError, load_scenario, parse_scenario
from bench.scenario.perturb import apply_factors, parse_factors, perturbable_keys, rig_to_toml
from protocol.errors import ConfigError

LAB = Path(__file__).resolve().parents[2] / "rig_emulator" / "rigs" / "lab.toml"


def _lab() -> dict:
    return tomllib.loads(LAB.read_text())


def test_factors_multiply_the_named_values_and_nothing_else() -> None:
    doc = _lab()
    out = apply_factors(doc, {"friction.sigma2_N_s_per_m": 0.5, "rig.mass_kg": 2.0})
    assert out["friction"]["sigma2_N_s_per_m"] == 0.5 * doc["friction"]["sigma2_N_s_per_m"]
    assert out["rig"]["mass_kg"] == 2 * doc["rig"]["mass_kg"]
    assert doc["rig"]["mass_kg"] == 970.0  # the input is not changed
    untouched = set(perturbable_keys(doc)) - {"friction.sigma2_N_s_per_m", "rig.mass_kg"}
    for key in untouched:
        section, name = key.split(".")
        assert out[section][name] == doc[section][name]


def test_the_written_rig_file_reads_back_equal() -> None:
    out = apply_factors(_lab(), {"friction.stiction_force_N": 1.3})
    again = tomllib.loads(rig_to_toml(out, "perturbed"))
    assert again == out


def test_unknown_key_names_it_and_the_valid_keys() -> None:
    with pytest.raises(
        ConfigError,
        match=r"'friction.sigma9' is not a number of the rig file; "
        r"valid keys: .*friction.sigma2_N_s_per_m",
    ):
        apply_factors(_lab(), {"friction.sigma9": 2.0})
    with pytest.raises(ConfigError, match=r"rig\.name"):  # a string is not perturbable
        apply_factors(_lab(), {"rig.name": 2.0})


@pytest.mark.parametrize("value", [0, -1.0, math.nan, math.inf, "2", True, 1e7])
def test_bad_factors_name_the_value_and_the_range(value: object) -> None:
    with pytest.raises(ConfigError, match=r"where: friction.sigma2_N_s_per_m: .*\[1e-06, 1e\+06\]"):
        parse_factors({"friction.sigma2_N_s_per_m": value}, "where")


def test_nested_tables_are_dotted_keys_and_ranges_only_where_allowed() -> None:
    assert parse_factors({"friction": {"sigma2_N_s_per_m": 0.5}}, "w") == {
        "friction.sigma2_N_s_per_m": 0.5
    }
    with pytest.raises(ConfigError, match="a range is not allowed here"):
        parse_factors({"rig.mass_kg": [0.5, 2.0]}, "w")
    assert parse_factors({"rig.mass_kg": [0.5, 2.0]}, "w", allow_ranges=True) == {
        "rig.mass_kg": (0.5, 2.0)
    }
    with pytest.raises(ConfigError, match="lo must not exceed hi"):
        parse_factors({"rig.mass_kg": [2.0, 0.5]}, "w", allow_ranges=True)


def test_scenario_rig_table_with_perturb_round_trips() -> None:
    text = (
        load_scenario("exp1")
        .to_toml()
        .replace(
            '[rig]\nname = "lab"\n',
            '[rig]\nname = "lab"\n\n[rig.perturb]\n"friction.sigma2_N_s_per_m" = 0.5\n'
            "rig.mass_kg = 2.0\n",
        )
    )
    s = parse_scenario(text, "p.toml")
    assert s.rig == "lab"
    assert s.rig_perturb == {"friction.sigma2_N_s_per_m": 0.5, "rig.mass_kg": 2.0}
    assert parse_scenario(s.to_toml(), "again").rig_perturb == s.rig_perturb


def test_scenario_perturb_error_names_the_line() -> None:
    text = (
        load_scenario("exp1")
        .to_toml()
        .replace(
            '[rig]\nname = "lab"\n', '[rig]\nname = "lab"\n[rig.perturb]\n"rig.mass_kg" = -2\n'
        )
    )
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith('"rig.mass_kg"'))
    with pytest.raises(
        ScenarioError, match=rf"^p.toml:{line}: rig.perturb: rig.mass_kg: factor -2"
    ):
        parse_scenario(text, "p.toml")
