"""What the nodes get: the emulator its (perturbed) rig file from the run folder, the DUT its own
datasheet, never the emulator's file; both checked before anything starts."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from bench.run.runner import BenchRun, RunOptions, run_scenario
from bench.scenario.load import parse_scenario
from bench.scenario.node_inputs import check_rig_text, controller_datasheet, write_rig_file
from protocol.errors import ConfigError
from rig_emulator.params import load_rig

SHORT = parse_scenario(
    """\
name = "inputs"
duration_s = 1.6
[rig]
name = "lab"
[start]
position_mm = 199.5
[trajectory]
start_mm = 205.0
[[trajectory.speed]]
at_s = 0.0
mm_per_s = 1.0
[[load]]
at_s = 0.0
force_kN = 300.0
""",
    "inputs.toml",
)


def test_the_emulator_runs_the_perturbed_rig_file_of_the_run_folder(tmp_path: Path) -> None:
    s = replace(SHORT, rig_perturb={"friction.sigma2_N_s_per_m": 0.5, "rig.mass_kg": 2.0})
    path = write_rig_file(s, tmp_path)
    assert path == tmp_path / "rig.toml"
    perturbed, nominal = load_rig(str(path)), load_rig("lab")
    assert perturbed.sigma2_N_s_per_m == 0.5 * nominal.sigma2_N_s_per_m
    assert perturbed.mass_kg == 2 * nominal.mass_kg
    assert perturbed.coulomb_force_N == nominal.coulomb_force_N
    assert "friction.sigma2_N_s_per_m x 0.5" in path.read_text().splitlines()[0]


def test_the_dut_gets_its_datasheet_never_the_rig_file(tmp_path: Path) -> None:
    run = BenchRun(
        replace(SHORT, rig_perturb={"rig.mass_kg": 2.0}),
        RunOptions(out=tmp_path / "r", record_rrd=False),
    )
    nodes = {node.name: node for node in run._make_nodes(run._write_inputs())}
    rig_args, ctl_args = nodes["rig"].argv, nodes["controller"].argv
    assert rig_args[rig_args.index("--rig") + 1] == str(tmp_path / "r" / "rig.toml")
    datasheet = Path(ctl_args[ctl_args.index("--datasheet") + 1])
    assert datasheet.parts[-3:] == ("controller", "configs", "lab.toml")
    assert not any("rig.toml" in a or "rigs" in a for a in ctl_args)


@pytest.mark.parametrize(
    ("rig", "chosen", "expected"),
    [
        ("lab", None, "lab.toml"),
        ("machine", None, "machine.toml"),
        ("lab-hydraulic", None, "lab.toml"),
        ("lab", "machine", "machine.toml"),
    ],
)
def test_the_datasheet_is_the_rig_family_or_the_scenarios_choice(
    rig: str, chosen: str | None, expected: str
) -> None:
    s = replace(SHORT, rig=rig, controller_datasheet=chosen)
    assert Path(controller_datasheet(s)).name == expected


def test_a_rig_without_a_datasheet_family_says_what_to_set(tmp_path: Path) -> None:
    rig = tmp_path / "mine.toml"
    text = (Path(__file__).resolve().parents[2] / "rig_emulator" / "rigs" / "lab.toml").read_text()
    rig.write_text(text.replace('name = "lab"', 'name = "tbm7"'))
    s = replace(SHORT, rig="mine.toml", source=str(tmp_path / "s.toml"))
    with pytest.raises(
        ConfigError,
        match="family 'tbm7', which has no controller datasheet "
        r"\(lab, machine\); set controller_datasheet",
    ):
        controller_datasheet(s)


def test_a_perturbation_that_breaks_the_rig_is_refused_before_the_run(tmp_path: Path) -> None:
    s = replace(SHORT, rig_perturb={"friction.coulomb_force_N": 2.0})  # above the stiction
    with pytest.raises(
        ConfigError,
        match=r"stiction_force_N: .* \(stiction must not be below "
        "the Coulomb force\\) \\(lab.toml perturbed by the scenario's \\[rig.perturb\\]: "
        "friction.coulomb_force_N x 2.0\\)",
    ):
        run_scenario(s, RunOptions(out=tmp_path / "r", record_rrd=False))
    assert not (tmp_path / "r" / "can.log").exists()  # nothing ran
    with pytest.raises(ConfigError, match=r"^mine: .*stiction"):
        check_rig_text((tmp_path / "r" / "rig.toml").read_text(), "mine")


def test_a_bad_value_in_the_users_rig_file_names_that_file_and_line(tmp_path: Path) -> None:
    """Not this run's copy of it (re-written without comments, so its lines differ)."""
    shipped = (Path(load_rig.__code__.co_filename).parent / "rigs" / "lab.toml").read_text()
    mine = tmp_path / "mine.toml"
    mine.write_text(shipped.replace("mass_kg = 970.0", "mass_kg = -5.0"))
    line = 1 + shipped.splitlines().index(
        next(x for x in shipped.splitlines() if x.startswith("mass_kg = 970.0"))
    )
    with pytest.raises(ConfigError, match=rf"{mine}:{line}: mass_kg: -5.0 is outside"):
        run_scenario(
            replace(SHORT, rig=str(mine)), RunOptions(out=tmp_path / "r", record_rrd=False)
        )
    assert not (tmp_path / "r" / "can.log").exists()  # nothing ran


def test_a_refusal_that_is_not_the_rig_files_is_passed_on_as_it_is(tmp_path: Path) -> None:
    for scenario in (
        replace(SHORT, start_position_mm=5000.0),
        replace(SHORT, start_position_mm=5000.0, rig_perturb={"rig.mass_kg": 2.0}),
    ):
        with pytest.raises(ConfigError) as info:
            run_scenario(scenario, RunOptions(out=tmp_path / "r", record_rrd=False, overwrite=True))
        assert str(info.value) == (
            "rig_emulator: error: --start-position-mm 5000.0 is outside the stroke of rig "
            "'lab': [0, 500] mm"
        )  # nothing about the rig file or its perturbation


def test_the_perturbed_plant_changes_the_run(tmp_path: Path) -> None:
    longer = replace(SHORT, duration_s=6.0)
    nominal = run_scenario(longer, RunOptions(out=tmp_path / "n", record_rrd=False))
    heavy = run_scenario(
        replace(longer, rig_perturb={"rig.mass_kg": 3.0}),
        RunOptions(out=tmp_path / "h", record_rrd=False),
    )
    n, h = nominal.summary["metrics"], heavy.summary["metrics"]
    assert n != h  # the same DUT and datasheet, another plant: other figures
    assert "rig.mass_kg" in (tmp_path / "h" / "scenario.toml").read_text()
