"""Every command line answers a bad input with ONE line on stderr and exit 2, never a traceback.

Each case is a process of its own running ``python -m bench``, ``python -m rig_emulator`` or
``python -m controller`` (bounded: a fixed list and a few Hypothesis draws), forked from one that
imported them (:class:`tests.support.CommandForks`); the interpreter's own decoding of a bad
command line is shown by real ``python -m`` start-ups. The loaders are fuzzed in
``test_input_fuzz.py``.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.support import CommandForks, run_module

SHORT = """\
name = "short"
duration_s = 1.0
rig = "lab"
[start]
position_mm = 199.5
[trajectory]
start_mm = 205.0
[[trajectory.speed]]
at_s = 0.0
mm_per_s = 1.0
"""


def _one_line(proc: subprocess.CompletedProcess[bytes]) -> str:
    err = proc.stderr.decode(errors="replace")
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, err)
    return lines[0]


def _scenario(tmp_path: Path, text: str, name: str = "s.toml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.fixture()
def a_file(tmp_path: Path) -> str:
    path = tmp_path / "a_file"
    path.write_text("not a folder")
    return str(path)


def _top(text: str, line: str) -> str:
    """``line`` among the top-level keys (before the first table)."""
    return text.replace('rig = "lab"\n', f'rig = "lab"\n{line}\n', 1)


BENCH_CASES = [  # (scenario edit, extra args, what the one line must say)
    (lambda t: _top(t, "load = 5"), [], r"s.toml:4: load: 5 is not an array of tables"),
    (lambda t: _top(t, "expect = 5"), [], r"s.toml:4: expect: 5 is not a table"),
    (
        lambda t: t.replace("duration_s = 1.0", "duration_s = 1.0\nperiod_s = 1.0"),
        [],
        r"s.toml:3: period_s: 1.0 is out of range; valid: in [0.001, 0.65535]",
    ),
    (
        lambda t: t.replace("mm_per_s = 1.0", "mm_per_s = nan"),
        [],
        "s.toml:10: trajectory.speed[0].mm_per_s: nan is out of range; valid: in [-32.768, 32.767]",
    ),
    (
        lambda t: t.replace("duration_s = 1.0", "duration_s = 1" + "0" * 400),
        [],
        r"duration_s: an integer of 401 digits is out of range",
    ),
    (lambda t: t + "[faults]\nrig = " + "[" * 2000 + "]" * 2000 + "\n", [], r"nested too deep"),
    (
        lambda t: t.replace('rig = "lab"', 'rig = "lab"\ncontroller_datasheet = 3'),
        [],
        r"controller_datasheet: 3 must name a controller datasheet",
    ),
    (
        lambda t: t.replace(
            'rig = "lab"', '[rig]\nname = "lab"\n[rig.perturb]\n"friction.sigma9" = 0.5\n[x]'
        ).replace("[x]\n", ""),
        [],
        r"'friction.sigma9' is not a number of the rig file; valid keys:",
    ),
    (lambda t: t, ["--seed", "-3"], r"argument --seed: '-3' is not an integer in [0, "),
    (lambda t: t, ["--latency-s", "inf"], r"argument --latency-s: 'inf' is out of range"),
    (lambda t: t, ["--bus", "socketcan:can0", "--arm"], r"cannot open the socketcan interface"),
    (lambda t: t, ["--bus", "socketcan:can0"], r"nothing is sent to it without --arm"),
    (lambda t: t, ["--controller", "no.such.module:Law"], r"cannot import 'no.such.module'"),
    (lambda t: t, ["--controller", "os:path"], r"lacks from_config"),
    (lambda t: t, ["--mode", "fast"], r"invalid choice: 'fast'"),
]


@pytest.mark.parametrize(("edit", "args", "says"), BENCH_CASES)
def test_bench_run_bad_input(
    forks: CommandForks, tmp_path: Path, edit, args: list[str], says: str
) -> None:
    path = _scenario(tmp_path, edit(SHORT))
    line = _one_line(forks.run("bench", "run", path, "--out", str(tmp_path / "run"), *args))
    assert says in line


def test_bench_run_latin1_scenario_and_out_on_a_file(
    forks: CommandForks, tmp_path: Path, a_file: str
) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(
        SHORT.replace('name = "short"', 'name = "short"\ndescription = "Gerät"').encode("latin-1")
    )
    assert "not UTF-8 text (byte" in _one_line(forks.run("bench", "run", str(path)))
    line = _one_line(forks.run("bench", "run", _scenario(tmp_path, SHORT), "--out", a_file))
    assert f"--out {a_file}: is a file" in line


def test_non_utf8_bytes_on_the_command_line() -> None:
    """Real interpreter start-ups: the bytes are decoded by Python itself, then refused."""
    bad = b"caf\xe9.toml"
    assert "'caf\\udce9.toml' is not valid text" in _one_line(run_module("bench", "run", bad))
    rig = run_module("rig_emulator", "--rig", bad, "--bus", "virtual")
    assert "not valid text" in _one_line(rig)
    assert "not valid text" in _one_line(run_module("controller", "--law", b"x\xff:Y"))


NODE_CASES = [
    (
        "rig_emulator",
        ["--rig", "lab", "--bus", "virtual", "--start-position-mm", "nan"],
        "argument --start-position-mm: 'nan' is out of range; valid: [-41943, 41943] mm",
    ),
    (
        "rig_emulator",
        ["--rig", "lab", "--bus", "virtual", "--start-position-mm", "900"],
        "--start-position-mm 900.0 is outside the stroke of rig 'lab': [0, 500] mm",
    ),
    (
        "rig_emulator",
        ["--rig", "lab", "--bus", "socketcan:can0", "--arm"],
        "cannot open the socketcan interface",
    ),
    ("rig_emulator", ["--rig", "nowhere", "--bus", "virtual"], "neither a shipped rig"),
    ("rig_emulator", ["--rig", "lab", "--bus", "virtual", "--seed", "1e3"], "argument --seed"),
    (
        "controller",
        ["--law", "pid", "--datasheet", "lab", "--velocity", "psychic"],
        "invalid choice: 'psychic'",
    ),
    (
        "controller",
        ["--law", "lugre", "--bus", "socketcan:can0", "--arm"],
        "cannot open the socketcan interface",
    ),
    (
        "controller",
        ["--datasheet", "rig_emulator/rigs/lab.toml"],
        "is the emulator's rig file, not a controller datasheet",
    ),
    ("controller", ["--law", "tests.controller.misbehaving_laws:NoSuchLaw"], "has no 'NoSuchLaw'"),
    (
        "bench",
        ["rig", "--rig", "lab", "--bus", "virtual", "--latency-s", "-1"],
        "argument --latency-s: '-1' is out of range; valid: [0, 60] s",
    ),
    (
        "bench",
        ["controller", "--law", "pid", "--datasheet", "no-such-sheet"],
        "--datasheet 'no-such-sheet' is neither a shipped datasheet (lab, machine) nor a TOML file",
    ),
]


@pytest.mark.parametrize(("module", "args", "says"), NODE_CASES)
def test_node_bad_input(forks: CommandForks, module: str, args: list[str], says: str) -> None:
    assert says in _one_line(forks.run(module, *args))


def test_a_gains_file_with_bad_values(forks: CommandForks, tmp_path: Path) -> None:
    gains = tmp_path / "g.toml"
    gains.write_text("kp_N_per_m = 1" + "0" * 400 + "\nki_N_per_m_s = 0.0\n")
    line = _one_line(forks.run("controller", "--law", "pid", "--gains", str(gains), "--check"))
    assert "law 'pid'" in line and "kp_N_per_m" in line


OPTIONS = [
    "--controller",
    "--rig",
    "--bus",
    "--mode",
    "--seed",
    "--latency-s",
    "--peer-timeout-s",
    "--startup-timeout-s",
    "--faults",
]
VALUES = st.one_of(
    st.sampled_from(
        [
            "nan",
            "-inf",
            "-1",
            "1e999",
            "9" * 30,
            "",
            "lab",
            "virtual",
            "zenoh:x?y=z",
            "socketcan:can0",
            "a:b",
        ]
    ),
    st.text(st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=8),
)


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.lists(st.tuples(st.sampled_from(OPTIONS), VALUES), min_size=1, max_size=3))
def test_bench_run_random_options_end_in_one_line(
    forks: CommandForks, a_file: str, options: list[tuple[str, str]]
) -> None:
    argv = [x for pair in options for x in pair]
    # --out on a file last: whatever the options, nothing runs, and the answer is one line
    _one_line(forks.run("bench", "run", "exp1", *argv, "--out", a_file))
