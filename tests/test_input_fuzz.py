"""No input ends in a traceback: every loader and node ``main`` answers a bad value with ONE line.

Hypothesis mutates valid files (a value replaced by a wrong type, NaN/inf, a huge or deeply
nested value; a key deleted or added) and throws raw bytes (latin-1, garbage) at the file
loaders. The property: the loader returns, or raises :class:`ConfigError` with a one-line message
that names something; nothing else escapes. The CLIs themselves are in ``test_cli_inputs.py``.
"""

from __future__ import annotations

import contextlib
import io
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.campaign.file import load_campaign, parse_campaign
from bench.scenario.fault_tables import load_faults_file
from bench.scenario.load import load_scenario, parse_scenario
from bench.scenario.perturb import apply_factors, parse_factors
from controller import cli as controller_cli
from controller.config import load_config, parse_config
from controller.registry import build_loop
from protocol.bus_faults import load_bus_faults, parse_bus_faults
from protocol.errors import ConfigError
from protocol.files import toml_key, toml_value
from rig_emulator import cli as rig_cli
from rig_emulator.params import load_rig, parse_rig
from rig_emulator.plant_faults import load_faults, parse_faults

REPO = Path(__file__).resolve().parents[1]
FUZZ = settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

SCENARIO = (REPO / "bench" / "scenario" / "builtin" / "sim3.toml").read_text()
RIG = (REPO / "rig_emulator" / "rigs" / "lab.toml").read_text()
DATASHEET = (REPO / "controller" / "configs" / "lab.toml").read_text()
RIG_FAULTS = """
[faults]
seed = 7
[[faults.encoder]]
kind = "jump"
from_s = 1.0
jump_mm = 0.2
[[faults.gauge]]
gauge = "thrust"
bias_MPa = 0.5
[[faults.valve]]
valve = "thrust"
kind = "lag"
time_constant_s = 0.3
[[faults.load]]
kind = "ramp"
force_kN = 100.0
from_mm = 230.0
ramp_s = 5.0
[[faults.friction]]
from_mm = 225.0
until_mm = 240.0
coulomb_scale = 1.5
"""
CAMPAIGN = """
name = "fuzz"
scenarios = ["exp1", "sim3"]
controllers = ["lugre", "pid"]
seeds = [1, 2]
draw_seed = 3
cell_timeout_s = 600.0

[[perturb]]
name = "nominal"

[[perturb]]
name = "soft-friction"
"friction.sigma2_N_s_per_m" = 0.5

[[perturb]]
name = "mc"
draws = 4
"rig.mass_kg" = [0.8, 1.2]

[faults.bus]
seed = 3
"""
BUS_FAULTS = """
[faults.bus]
seed = 3
[[faults.bus.rule]]
message = "ThrustCmd"
drop_rate = 0.05
after_frames = 10
[[faults.bus.node]]
node = "controller"
silent_after_frames = 200
"""


def _nested(depth: int) -> Any:
    value: Any = 1
    for i in range(depth):
        value = [value] if i % 2 else {"x": value}
    return value


NASTY = st.one_of(
    st.text(max_size=12),
    st.integers(),
    st.sampled_from([10**400, -(10**400), 2**64, -1, 0]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.lists(st.one_of(st.integers(), st.text(max_size=4)), max_size=3),
    st.dictionaries(st.text(min_size=1, max_size=5), st.integers(), max_size=2),
    st.integers(1, 400).map(_nested),
)


def dump(doc: dict[str, Any]) -> str:
    """Any parsed document back to TOML, every table inline (good enough for fuzzing)."""
    return "\n".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in doc.items()) + "\n"


@st.composite
def mutated(draw: st.DrawFn, text: str) -> str:
    """``text`` (TOML) with 1-3 mutations: a value replaced, a key deleted, a key added."""
    doc = tomllib.loads(text)
    for _ in range(draw(st.integers(1, 3))):
        node: Any = doc
        while True:  # walk down to a table or an array
            keys = list(node) if isinstance(node, dict) else list(range(len(node)))
            if not keys:
                break
            key = draw(st.sampled_from(keys))
            child = node[key]
            if isinstance(child, dict | list) and child and draw(st.booleans()):
                node = child
                continue
            action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
            if action == "replace":
                node[key] = draw(NASTY)
            elif action == "delete":
                del node[key]
            elif isinstance(node, dict):
                node[draw(st.text(min_size=1, max_size=8))] = draw(NASTY)
            else:
                node.append(draw(NASTY))
            break
    return dump(doc)


def one_line(call: Callable[[], Any]) -> None:
    """``call()`` returns, or raises ConfigError with one line; nothing else."""
    try:
        call()
    except ConfigError as err:
        message = str(err)
        assert message and "\n" not in message, repr(message)
        assert len(message) < 2000, message[:200]


def test_the_dumper_round_trips_the_shipped_files() -> None:
    for text in (SCENARIO, RIG, DATASHEET, RIG_FAULTS, BUS_FAULTS):
        assert tomllib.loads(dump(tomllib.loads(text))) == tomllib.loads(text)


@FUZZ
@given(mutated(SCENARIO))
def test_scenario_loader(text: str) -> None:
    def load() -> None:
        s = parse_scenario(text, "fuzz.toml")
        parse_scenario(s.to_toml(), "resolved.toml")  # what the run folder keeps reads back

    one_line(load)


@FUZZ
@given(mutated(CAMPAIGN))
def test_campaign_loader(text: str) -> None:
    one_line(lambda: parse_campaign(text, "fuzz.toml"))


@FUZZ
@given(mutated(RIG))
def test_rig_loader(text: str) -> None:
    one_line(lambda: parse_rig(text, "fuzz.toml"))


@FUZZ
@given(mutated(DATASHEET))
def test_controller_datasheet_and_gains(text: str) -> None:
    def load() -> None:
        config = parse_config(text, "fuzz.toml")
        for law in ("lugre", "baseline", "pid"):
            if law in config.laws:
                build_loop(law, config)

    one_line(load)


@FUZZ
@given(mutated(RIG_FAULTS))
def test_rig_fault_loader(text: str) -> None:
    one_line(lambda: parse_faults(tomllib.loads(text), "fuzz.toml"))


@FUZZ
@given(mutated(BUS_FAULTS))
def test_bus_fault_loader(text: str) -> None:
    def load() -> None:
        doc = tomllib.loads(text)
        faults = doc.get("faults", {})
        parse_bus_faults(faults.get("bus", {}) if isinstance(faults, dict) else faults)

    one_line(load)


@FUZZ
@given(st.dictionaries(st.text(max_size=30), NASTY, max_size=4))
def test_perturbation_factors(table: dict[str, Any]) -> None:
    def load() -> None:
        apply_factors(tomllib.loads(RIG), parse_factors(table, "rig.perturb"))

    one_line(load)


def _mutated_bytes(data: bytes, edits: list[tuple[int, int]]) -> bytes:
    out = bytearray(data)
    for position, byte in edits:
        out[position % len(out)] = byte
    return bytes(out)


FILE_LOADERS: dict[str, tuple[str, Callable[[str], Any]]] = {
    "scenario": (SCENARIO, load_scenario),
    "rig": (RIG, load_rig),
    "datasheet": (DATASHEET, load_config),
    "rig faults": (RIG_FAULTS, load_faults),
    "bus faults": (BUS_FAULTS, load_bus_faults),
    "--faults": (
        RIG_FAULTS + BUS_FAULTS.replace("[faults.bus]", "[faults.bus]", 1),
        lambda p: load_faults_file(Path(p)),
    ),
    "campaign": (CAMPAIGN, load_campaign),
}


@pytest.mark.parametrize("what", sorted(FILE_LOADERS))
def test_a_file_nested_beyond_reason_is_one_line(tmp_path: Path, what: str) -> None:
    text, loader = FILE_LOADERS[what]
    path = tmp_path / "deep.toml"
    path.write_text("deep = " + "[" * 5000 + "]" * 5000 + "\n" + text)
    with pytest.raises(ConfigError, match="nested too deep") as err:
        loader(str(path))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("what", sorted(FILE_LOADERS))
@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    edits=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=6)
)
def test_files_with_bad_bytes(tmp_path: Path, what: str, edits: list[tuple[int, int]]) -> None:
    text, loader = FILE_LOADERS[what]
    path = tmp_path / "fuzz.toml"
    path.write_bytes(_mutated_bytes(text.encode(), edits))
    one_line(lambda: loader(str(path)))


@pytest.mark.parametrize("what", sorted(FILE_LOADERS))
def test_a_latin1_file_names_the_byte_and_the_fix(tmp_path: Path, what: str) -> None:
    text, loader = FILE_LOADERS[what]
    path = tmp_path / "latin1.toml"
    path.write_bytes(("# Vortrieb: Schildmaschine, Gerät\n" + text).encode("latin-1"))
    with pytest.raises(
        ConfigError,
        match=r"not UTF-8 text \(byte \d+: b'\\xe4'\); save it as "
        r"UTF-8",
    ) as err:
        loader(str(path))
    assert "\n" not in str(err.value)


def _main(main: Callable[..., int], argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(argv)
    return code, err.getvalue()


ARG = st.one_of(
    st.sampled_from(
        [
            "nan",
            "inf",
            "-inf",
            "-1",
            "1e400",
            "9" * 50,
            "",
            "x",
            "0x10",
            "\udcff",
            "a\x00b",
            "lab",
            "machine",
            "1",
        ]
    ),
    st.text(max_size=10),
)
RIG_OPTIONS = ["--rig", "--start-position-mm", "--latency-s", "--seed", "--faults", "--log-level"]
CTL_OPTIONS = ["--law", "--datasheet", "--gains", "--velocity", "--log-level"]


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(RIG_OPTIONS), ARG), max_size=4))
def test_rig_main_checks_any_option_values(options: list[tuple[str, str]]) -> None:
    argv = ["--rig", "lab", "--bus", "virtual"] + [x for pair in options for x in pair]
    code, err = _main(rig_cli.main, [*argv, "--check"])
    assert code in (0, 2), err
    assert code == 0 or len(err.strip().splitlines()) == 1, err


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(CTL_OPTIONS), ARG), max_size=3))
def test_controller_main_checks_any_option_values(options: list[tuple[str, str]]) -> None:
    argv = [x for pair in options for x in pair]
    code, err = _main(controller_cli.main, [*argv, "--check"])
    assert code in (0, 2), err
    assert code == 0 or len(err.strip().splitlines()) == 1, err
