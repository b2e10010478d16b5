"""The scenario format: the built-ins load, round-trip, and bad files name the key and line."""

from __future__ import annotations

import pytest

from bench.scenario.load import ScenarioError, builtin_names, load_scenario, parse_scenario

GOOD = """\
name = "t1"
description = "test"
rig = "lab"
duration_s = 10.0
[start]
position_mm = 199.5
[trajectory]
start_mm = 205.0
[[trajectory.speed]]
at_s = 0.0
mm_per_s = 1.0
[[trajectory.speed]]
at_s = 5.0
mm_per_s = 0.5
[[load]]
at_s = 0.0
force_kN = 300.0
[[load]]
from_mm = 210.0
force_kN = 400.0
ramp_s = 2.0
[expect]
settle_time_s_max = 8.0
"""


def test_builtins_are_the_papers_five_and_the_hydraulic_creep() -> None:
    assert builtin_names() == ["creep-hydraulic", "exp1", "exp2", "sim1", "sim2", "sim3"]
    exp1 = load_scenario("exp1")
    assert (exp1.rig, exp1.start_position_mm, exp1.trajectory_start_mm) == ("lab", 199.5, 205.0)
    assert exp1.reference_mm(30.0) == pytest.approx(235.0)  # the paper: 235 mm at 30 s
    assert load_scenario("exp2").reference_mm(30.0) == pytest.approx(220.0)
    sim3 = load_scenario("sim3")
    assert [(c.force_kN, c.from_mm) for c in sim3.loads] == [(4000.0, None), (5000.0, 40.0)]


@pytest.mark.parametrize("name", ["creep-hydraulic", "exp1", "exp2", "sim1", "sim2", "sim3"])
def test_resolved_scenario_round_trips(name: str) -> None:
    s = load_scenario(name)
    again = parse_scenario(s.to_toml(), "resolved")
    assert again.speeds == s.speeds and again.loads == s.loads and again.expect == s.expect
    assert again.steps == s.steps == round(s.duration_s / 0.08)


def test_good_scenario_defaults_and_reference() -> None:
    s = parse_scenario(GOOD, "good.toml")
    assert s.period_s == 0.08 and s.steps == 125
    assert s.speed_at(4.99) == 1.0 and s.speed_at(5.0) == 0.5
    # the change at 5 s takes effect at the next step, 5.04 s (bench.scenario.reference)
    assert s.reference_mm(9.0) == pytest.approx(205.0 + 5.04 + 0.5 * (9.0 - 5.04))
    assert s.loads[1].ramp_s == 2.0


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            lambda t: t.replace("duration_s = 10.0", "duration_s = -1.0"),
            r"good.toml:4: duration_s: -1.0 is out of range",
        ),
        (  # the bound it names holds the value refused
            lambda t: t.replace("duration_s = 10.0", "duration_s = 1e8"),
            r"good.toml:4: duration_s: 100000000.0 is out of range; valid: in \(0.0, 86400.0\]",
        ),
        (
            lambda t: t.replace("[start]\nposition_mm", "[start]\nposition_m"),
            r"good.toml:6: start.position_m: unknown key; valid keys: \['position_mm'\]",
        ),
        (
            lambda t: t.replace('rig = "lab"', 'rig = "lab"\ncolour = 3'),
            r"good.toml:4: colour: unknown key",
        ),
        (lambda t: t.split("[trajectory]")[0] + "[expect]\n", r"trajectory: missing"),
        (
            lambda t: t.replace("mm_per_s = 0.5", "mm_per_s = 99.0"),
            r"good.toml:14: trajectory.speed\[1\].mm_per_s: 99.0 is out of range; valid: in "
            r"\[-32.768, 32.767\]",
        ),  # the DBC's DesiredSpeed
        (
            lambda t: t.replace("at_s = 5.0", "at_s = 0.0"),
            r"trajectory.speed\[1\].at_s: 0.0 must be later",
        ),
        (lambda t: t.replace("from_mm = 210.0\n", ""), r"load\[1\].force_kN: give exactly one"),
        (
            lambda t: t.replace("force_kN = 300.0", 'force_kN = "lots"'),
            r"load\[0\].force_kN: 'lots' is not a number",
        ),
        (lambda t: t.replace("settle_time_s_max", "settle_s_max"), r"expect.settle_s_max: unknown"),
        (lambda t: t + "oops", r"not valid TOML"),
    ],
)
def test_malformed_scenarios_name_the_key(edit, match) -> None:
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(edit(GOOD), "good.toml")


def test_unknown_builtin_lists_the_valid_ones() -> None:
    with pytest.raises(
        ScenarioError,
        match=r"^scenario: 'exp3' is neither a shipped scenario "
        r"\(creep-hydraulic, exp1, exp2, sim1, sim2, sim3\)",
    ):
        load_scenario("exp3")


def test_loads_by_time_and_by_position_with_a_ramp() -> None:
    s = parse_scenario(GOOD, "good.toml")  # 300 kN from 0 s; 400 kN ramped over 2 s from 210 mm
    fired: dict[int, float] = {}
    assert s.load_kN(0.0, 199.5, fired) == 300.0
    assert s.load_kN(3.0, 209.9, fired) == 300.0 and fired == {}
    assert s.load_kN(4.0, 210.0, fired) == 300.0 and fired == {1: 4.0}  # the ramp starts
    assert s.load_kN(5.0, 208.0, fired) == pytest.approx(350.0)  # stays fired if it falls back
    assert s.load_kN(6.0, 211.0, fired) == 400.0


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (
            '[[faults.bus.rule]]\nmessage = "ThrustCmd"\ndrop_rate = 2.0',
            r"^good.toml:\d+: faults.bus.rule.drop_rate = 2.0 is outside \[0, 1\]$",
        ),
        (
            '[[faults.bus.rule]]\nmessage = "Thrust"',
            r"^good.toml:\d+: faults.bus.rule.message: unknown message 'Thrust'; the DBC defines",
        ),
        ('[faults.bus]\nseed = "x"', r"^good.toml:\d+: faults.bus.seed: 'x' is not an integer$"),
        ("[faults.cosmic]\nx = 1", r"^good.toml:\d+: faults.cosmic: unknown section; valid:"),
    ],
)
def test_bad_bus_faults_name_the_key_and_its_line(extra: str, match: str) -> None:
    text = GOOD + extra + "\n"
    with pytest.raises(ScenarioError, match=match) as err:
        parse_scenario(text, "good.toml")
    line = int(str(err.value).split(":")[1])
    assert text.splitlines()[line - 1].strip() in extra.splitlines()
