"""Campaign files: the matrix they expand to, reproducible Monte-Carlo plants, clear errors."""

from __future__ import annotations

import textwrap
import tomllib
from pathlib import Path

import pytest

from bench.campaign.cells import draw_plants, expand
from bench.campaign.file import Perturbation, load_campaign, parse_campaign
from bench.scenario.load import Scenario, load_scenario
from bench.scenario.node_inputs import rig_document
from bench.scenario.perturb import rig_to_toml
from protocol.errors import ConfigError
from tests.bench.campaign_support import bench, scenario_toml, write_matrix_campaign

MC = """\
name = "mc"
scenarios = ["exp1"]
controllers = ["pid"]
seeds = [7]
draw_seed = {seed}
[[perturb]]
name = "random-plants"
draws = 5
"friction.stiction_force_N" = [0.8, 1.3]
"rig.mass_kg" = [0.5, 2.0]
"friction.sigma2_N_s_per_m" = 1.5
"""


def test_matrix_expands_to_every_cell_in_order(tmp_path: Path) -> None:
    cells = expand(load_campaign(write_matrix_campaign(tmp_path)))
    assert len(cells) == 16
    assert len({c.cell_id for c in cells}) == 16
    assert cells[0].cell_id == "tiny_a__pid__nominal__seed1"
    assert cells[-1].cell_id == "tiny_b__lugre-tuned__soft-friction__seed2"
    soft = [c for c in cells if c.perturb == "soft-friction"]
    assert all(dict(c.factors) == {"friction.sigma2_N_s_per_m": 0.5} for c in soft)
    # the plant's factors travel in the cell's scenario; the run applies them to its rig.toml
    assert all(c.scenario.rig_perturb == {"friction.sigma2_N_s_per_m": 0.5} for c in soft)
    assert '"friction.sigma2_N_s_per_m" = 0.5' in soft[0].scenario.to_toml()
    assert all(c.scenario.rig_perturb == {} for c in cells if c.perturb == "nominal")
    assert all(c.files == () for c in cells)  # a shipped rig: nothing to carry
    assert len({c.fingerprint for c in cells}) == 16


def test_a_users_rig_file_travels_with_the_cell(tmp_path: Path) -> None:
    rig_doc = rig_document(parse_scenario_named("exp1"))
    rig_doc["rig"]["mass_kg"] = 1234.0
    (tmp_path / "rigs").mkdir()
    (tmp_path / "rigs" / "heavy.toml").write_text(rig_to_toml(rig_doc))
    text = scenario_toml("heavy").replace('rig = "lab"', 'rig = "rigs/heavy.toml"')
    (tmp_path / "heavy.toml").write_text(text)
    (tmp_path / "c.toml").write_text(
        'name = "u"\nscenarios = ["heavy.toml"]\n'
        'controllers = ["pid"]\n[[perturb]]\nname = "light"\n'
        '"rig.mass_kg" = 0.5\n'
    )
    (cell,) = expand(load_campaign(tmp_path / "c.toml"))
    assert cell.scenario.rig == "rig.toml" and cell.scenario.rig_perturb == {"rig.mass_kg": 0.5}
    ((name, carried),) = cell.files
    assert name == "rig.toml" and tomllib.loads(carried)["rig"]["mass_kg"] == 1234.0


def test_a_shipped_hydraulic_rig_stays_a_name_and_scenarios_are_found_beside_the_campaign(
    tmp_path: Path,
) -> None:
    (tmp_path / "sc").mkdir()
    text = scenario_toml("hyd").replace('rig = "lab"', 'rig = "lab-hydraulic"')
    (tmp_path / "sc" / "hyd").write_text(text)  # a path without the .toml suffix
    (tmp_path / "c.toml").write_text(
        'name = "h"\nscenarios = ["sc/hyd", "exp1"]\ncontrollers = ["pid"]\n[[perturb]]\n'
        'name = "soft"\n"friction.sigma2_N_s_per_m" = 0.5\n'
    )
    hyd, exp1 = expand(load_campaign(tmp_path / "c.toml"))
    assert hyd.scenario.rig == "lab-hydraulic" and hyd.files == ()  # every worker has it
    assert hyd.scenario.source == str((tmp_path / "sc" / "hyd").resolve())
    assert exp1.scenario.rig == "lab" and exp1.files == ()


def test_monte_carlo_plants_are_seeded_uniform_and_shared_by_every_cell() -> None:
    campaign = parse_campaign(MC.format(seed=3))
    cells = expand(campaign)
    assert [c.cell_id for c in cells] == [f"exp1__pid__random-plants-{i}__seed7" for i in range(5)]
    again = expand(parse_campaign(MC.format(seed=3)))
    assert [c.factors for c in cells] == [c.factors for c in again]
    other = expand(parse_campaign(MC.format(seed=4)))
    assert [c.factors for c in cells] != [c.factors for c in other]
    for cell in cells:
        f = dict(cell.factors)
        assert 0.8 <= f["friction.stiction_force_N"] <= 1.3
        assert 0.5 <= f["rig.mass_kg"] <= 2.0
        assert f["friction.sigma2_N_s_per_m"] == 1.5
        assert cell.scenario.rig_perturb == f
    assert len({dict(c.factors)["rig.mass_kg"] for c in cells}) == 5


def test_draws_do_not_depend_on_the_order_of_perturbations() -> None:
    p = Perturbation("a", ranges={"rig.mass_kg": (0.5, 2.0)}, draws=3)
    assert draw_plants(p, 1) == draw_plants(p, 1)
    assert draw_plants(p, 1) != draw_plants(Perturbation("b", ranges=p.ranges, draws=3), 1)


def parse_scenario_named(name: str) -> Scenario:
    return load_scenario(name)


BAD = [
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\nsped = [1]\n',
        r"^<campaign>:4: sped: unknown key; valid keys: \['name'",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid", "pid"]\n',
        r"^<campaign>:3: controllers\[1\]: 'pid' is listed twice",
    ),
    (  # caught here, not as a config-error in every cell after a cluster started
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid", "lugre-tunde"]\n',
        r"^<campaign>:3: controllers\[1\]: 'lugre-tunde' is not one of \['lugre', "
        r"'lugre-tuned', .*\] or module:Class$",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["external"]\n',
        r"^<campaign>:3: controllers\[0\]: 'external' is not one of",  # no DUT by hand here
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\nbus = "can0"\n',
        r"^<campaign>:4: bus: 'can0' is not one of \['virtual', 'zenoh'\]",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\nseeds = [1, -2]\n',
        r"^<campaign>:4: seeds\[1\]: -2 must be an integer in \[0, 2\*\*31\)",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n[[perturb]]\nname = "n"\n'
        '[[perturb]]\nname = "s"\n"friction.sigma2_N_s_per_m" = [0.5, 1.0]\n',
        r"^<campaign>:8: perturb\[1\]\.friction\.sigma2_N_s_per_m: \[0\.5, 1\.0\]: a \[lo, hi\] "
        r"range needs draws",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n[[perturb]]\nname = "s"\n'
        'draws = 2\n"rig.mass_kg" = [2.0, 1.0]\n',
        r"^<campaign>:7: perturb\[0\]: rig\.mass_kg: \[2\.0, 1\.0\]: lo must not exceed hi$",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n[[perturb]]\nname = "s"\n'
        '"rig.mass_kg" = -1\n',
        r"^<campaign>:6: perturb\[0\]: rig\.mass_kg: factor -1 is out of range; valid: a finite "
        r"factor in \[1e-06, 1e\+06\]$",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n[[perturb]]\nname = "s"\n'
        "draws = 0\n",
        r"^<campaign>:6: perturb\[0\]\.draws: 0 must be an integer in \[1, ",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\ncell_timeout_s = 0\n',
        r"^<campaign>:4: cell_timeout_s: 0 must be a number of seconds > 0 and < 1e\+07$",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\ncell_timeout_s = 1' + "0" * 400,
        r"^<campaign>:4: cell_timeout_s: an integer of 401 digits must be a number of seconds > 0 ",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n[[perturb]]\nname = "s"\n'
        '"rig.mass_kg" = 1' + "0" * 400 + "\n",
        r"^<campaign>:6: perturb\[0\]: rig\.mass_kg: factor an integer of 401 digits is out of "
        "range",
    ),
    (
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n[faults]\nrrd = 1\nrrd = 2\n',
        r"^<campaign>: not valid TOML",
    ),
    ('name = "x"\nscenarios = ["exp1"\n', r"^<campaign>: not valid TOML"),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_files_name_the_key_and_line(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_campaign(text)


def test_unknown_scenario_and_rig_key_are_named_at_expansion(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('name = "x"\nscenarios = ["exp1", "nope"]\ncontrollers = ["pid"]\n')
    with pytest.raises(
        ConfigError,
        match=rf"^{path}:2: scenarios\[1\]: scenario: 'nope' is neither a shipped scenario "
        r"\(creep-hydraulic, exp1, exp2, sim1, sim2, sim3\) nor a TOML file$",
    ):
        expand(load_campaign(path))
    path.write_text(
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n[[perturb]]\n'
        'name = "s"\n"friction.sigma9" = 2.0\n'
    )
    with pytest.raises(
        ConfigError,
        match=rf"^{path}:6: perturb\[0\]\.friction\.sigma9: not a "
        r"numeric key of the rig file lab.toml of scenario exp1; valid: \[.*'rig.mass_kg'",
    ):
        expand(load_campaign(path))
    # a factor that leaves the rig's valid range is refused before anything runs
    path.write_text(
        'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n[[perturb]]\n'
        'name = "huge"\n"sensors.pressure_gauge_max_Pa" = 10.0\n'
    )
    with pytest.raises(ConfigError, match=rf"^{path}:5: perturb\[0\]: on the rig of exp1: "):
        expand(load_campaign(path))


def test_cells_whose_folder_names_would_clash_are_refused() -> None:
    text = 'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["my.laws:Law_A", "my.laws_Law:A"]\n'
    with pytest.raises(ConfigError, match=r"two cells are named 'exp1__my.laws_Law_A__nominal"):
        expand(parse_campaign(text))


def test_an_fmu_controller_is_named_by_its_path() -> None:
    text = 'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid", "fmu:laws/pi law.fmu"]\n'
    cells = expand(parse_campaign(text))
    assert [c.controller for c in cells] == ["pid", "fmu:laws/pi law.fmu"]  # run as it is
    assert cells[1].cell_id == "exp1__fmu_laws_pi_law.fmu__nominal__seed0"
    for bad in ("fmu:law.zip", "fmu:", "fmu: law.fmu", "fmu:laws/"):
        with pytest.raises(
            ConfigError, match=r"^<campaign>:3: controllers\[0\]: .* is not a controller name"
        ):
            parse_campaign(f'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["{bad}"]\n')


def test_campaign_faults_reach_every_cell_scenario(tmp_path: Path) -> None:
    (tmp_path / "t.toml").write_text(scenario_toml("t"))
    path = tmp_path / "c.toml"
    path.write_text(
        textwrap.dedent("""\
        name = "f"
        scenarios = ["t.toml"]
        controllers = ["pid"]
        [faults]
        [[faults.bus.rule]]
        message = "ThrustCmd"
        drop_rate = 0.05
        """)
    )
    (cell,) = expand(load_campaign(path))
    assert cell.scenario.faults["bus"]["rule"][0]["drop_rate"] == 0.05
    assert "drop_rate = 0.05" in cell.scenario.to_toml()


def test_the_command_says_one_line_and_exits_2(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\nmode = "fast"\n')
    done = bench("campaign", str(path), "--out", str(tmp_path / "out"), timeout_s=120)
    assert done.returncode == 2
    assert done.stderr.strip() == (
        f"bench: error: {path}:4: mode: 'fast' is not one of ['lockstep', 'realtime']"
    )
    assert not (tmp_path / "out").exists()
    path.write_text('name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n')
    done = bench("campaign", str(path), "--scheduler", "127.0.0.1:8786", timeout_s=120)
    assert done.returncode == 2
    assert done.stderr.strip() == (
        "bench: error: --scheduler '127.0.0.1:8786': expected tcp://HOST:PORT or tls://HOST:PORT"
    )
    # a tls:// scheduler without certificates: one line, before any connection is tried
    done = bench("campaign", str(path), "--scheduler", "tls://127.0.0.1:9", timeout_s=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == (
        "bench: error: --scheduler tls://127.0.0.1:9: a tls:// scheduler needs --tls-ca-file "
        "and --tls-cert (or distributed.comm.tls.ca-file / .client.cert in Dask's config)"
    )
    done = bench(
        "campaign", str(path), "--scheduler", "tls://127.0.0.1:9", "--tls-cert", "nosuch.pem"
    )
    assert done.returncode == 2
    assert done.stderr.strip() == "bench: error: --tls-cert nosuch.pem: no such file"
    done = bench("campaign", str(path), "--worker-wait-s", "0", timeout_s=120)
    assert done.returncode == 2
    assert done.stderr.strip() == "bench: error: --worker-wait-s 0.0: valid: > 0 and <= 86400"


def test_rrd_is_all_failed_or_none_and_the_older_booleans_still_read() -> None:
    head = 'name = "x"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n'
    assert parse_campaign(head).rrd == "all"
    for value, mode in (("true", "all"), ("false", "none"), ('"failed"', "failed")):
        assert parse_campaign(head + f"rrd = {value}\n").rrd == mode
    cells = expand(parse_campaign(head + 'rrd = "failed"\n'))
    assert {(c.rrd, c.records_rrd) for c in cells} == {("failed", False)}
    with pytest.raises(ConfigError) as err:
        parse_campaign(head + 'rrd = "some"\n', "c.toml")
    assert str(err.value) == "c.toml:4: rrd: 'some' is not one of ['all', 'failed', 'none']"
