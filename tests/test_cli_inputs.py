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


# -- the inputs that ended in a traceback, a wrong exit code, a false pass or hours of running ----

LAB = (Path(__file__).resolve().parents[1] / "controller" / "configs" / "lab.toml").read_text()


def _datasheet(tmp_path: Path, law: str, key: str, value: str) -> str:
    """The lab datasheet with ``key = value`` in the table of ``law``."""
    start = LAB.index(f"[laws.{law}]")
    at = LAB.index(f"\n{key} = ", start) + 1
    end = LAB.index("\n", at)
    path = tmp_path / f"{law}_{key}.toml"
    path.write_text(LAB[:at] + f"{key} = {value}" + LAB[end:])
    return str(path)


def _gains(tmp_path: Path, **values: float) -> str:
    table = {"k1_per_s": 1.5, "k2_per_s": 3.0, "lambda1": 1000.0, "lambda2": 1000.0}
    table |= {"lambda3": 1000.0, "lambda4": 200.0, **values}
    path = tmp_path / "gains.toml"
    path.write_text("".join(f"{k} = {v!r}\n" for k, v in table.items()))
    return str(path)


RUN_INPUTS = [  # (scenario edit, extra args, what the one line must say); all exit 2 at once
    (lambda t: t, ["--out", "x" * 300], "a folder name of 300 bytes is too long (at most 255)"),
    (lambda t: t, ["--bus", "zenoh?connect=tcp/127.0.0.1:99999"], "has port '99999'; valid"),
    (lambda t: t, ["--bus", "zenoh?connect=tcp/127.0.0.1:0"], "has port '0'; valid: an integer"),
    (lambda t: t, ["--bus", "zenoh?listen=none"], "listen=none without connect= reaches nobody"),
    (lambda t: t, ["--bus", "zenoh:" + "c" * 5002], "5002 characters; valid: 1 to 200"),
    (lambda t: t, ["--bus", "virtual:" + "c" * 5002], "5002 characters; valid: 1 to 200"),
    (lambda t: t, ["--bus", "zenoh:a/b"], "zenoh channel 'a/b' is not a name"),
    (lambda t: t, ["--bus", "virtual:x?foo=1"], "unknown option 'foo' of the virtual bus"),
    (lambda t: t, ["--controller", "external"], "--controller external on --bus virtual"),
    (lambda t: t, ["--rig", "external"], "--rig external on --bus virtual: nothing outside"),
    (
        lambda t: t.replace("start_mm = 205.0", "start_mm = 40000"),
        [],
        "trajectory.start_mm: 40000 mm is outside the stroke of rig 'lab'; valid: [0, 500] mm",
    ),
    (
        lambda t: t + "[[load]]\nat_s = 0.0\nforce_kN = 5000.0\n",
        [],
        "load[0].force_kN: 5000 kN is beyond what the load cylinders of rig 'lab' can make",
    ),
    (
        lambda t: t.replace("duration_s = 1.0", "duration_s = 86400\nperiod_s = 0.001"),
        [],
        "takes 86400000 steps (duration_s / period_s, period 0.001 s): more than --max-steps",
    ),
]


@pytest.mark.parametrize(("edit", "args", "says"), RUN_INPUTS)
def test_bench_run_input_refused_up_front(
    forks: CommandForks, tmp_path: Path, edit, args: list[str], says: str
) -> None:
    path = _scenario(tmp_path, edit(SHORT))
    argv = ["--out", str(tmp_path / "run"), "--no-rrd", *args]  # a later --out wins
    proc = forks.run("bench", "run", path, *argv, cwd=tmp_path)
    assert says in _one_line(proc)
    assert not (tmp_path / "run" / "summary.json").exists()  # refused before any run


def test_max_steps_is_configurable(forks: CommandForks, tmp_path: Path) -> None:
    path = _scenario(tmp_path, SHORT)  # 12 steps of 80 ms
    proc = forks.run("bench", "run", path, "--max-steps", "11", "--out", str(tmp_path / "r"))
    assert "takes 12 steps" in _one_line(proc) and "more than --max-steps 11" in _one_line(proc)
    argv = ["--max-steps", "12", "--out", str(tmp_path / "ok"), "--no-rrd", "--no-report"]
    assert forks.run("bench", "run", path, *argv).returncode in (0, 1)  # it ran, and was judged


def test_controller_check_checks_every_gain_of_every_law(
    forks: CommandForks, tmp_path: Path
) -> None:
    nan_pid = _datasheet(tmp_path, "pid", "kp_N_per_m", "nan")
    huge_lugre = _datasheet(tmp_path, "lugre", "k1_per_s", "1e308")
    cases = [  # (argv, what the line must say)
        (["--law", "lugre", "--datasheet", nan_pid], "law 'pid'"),
        (["--law", "lugre", "--datasheet", nan_pid, "--gains", _gains(tmp_path)], "law 'pid'"),
        (["--law", "lugre", "--datasheet", huge_lugre], "k1_per_s: 1e+308 is out of range"),
        (["--law", "lugre", "--gains", _gains(tmp_path, k1_per_s=1e308)], "1e+308 is out of"),
    ]
    for argv, says in cases:
        line = _one_line(forks.run("bench", "controller", *argv, "--check"))
        assert says in line, (argv, line)
    assert forks.run("bench", "controller", "--law", "pid", "--check").returncode == 0


def test_a_campaign_of_a_million_cells_is_refused_before_it_expands(
    forks: CommandForks, tmp_path: Path
) -> None:
    text = (
        'name = "big"\nscenarios = ["exp1"]\ncontrollers = ["lugre"]\nseeds = '
        f'{list(range(10))}\n[[perturb]]\nname = "mc"\ndraws = 100000\n'
        '"rig.mass_kg" = [0.8, 1.2]\n'
    )
    path = _scenario(tmp_path, text, "big.toml")
    line = _one_line(forks.run("bench", "campaign", path, "--out", str(tmp_path / "c")))
    assert "expands to 1000000 runs" in line and "max_cells = 10000" in line
    limit = _scenario(tmp_path, text.replace('name = "big"', 'name = "big"\nmax_cells = 0'))
    assert "max_cells: 0 must be an integer" in _one_line(
        forks.run("bench", "campaign", limit, "--out", str(tmp_path / "c"))
    )


@pytest.fixture(scope="module")
def a_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One short lockstep run (passed), for the commands that read run folders."""
    tmp = tmp_path_factory.mktemp("a_run")
    scenario = tmp / "s.toml"
    scenario.write_text(SHORT)
    out = tmp / "run"
    proc = run_module("bench", "run", str(scenario), "--out", str(out), "--no-rrd", "--no-report")
    assert proc.returncode in (0, 1), proc.stderr
    return out


def _copy(run: Path, tmp_path: Path, name: str) -> Path:
    import shutil

    target = tmp_path / name
    shutil.copytree(run, target, ignore=shutil.ignore_patterns(".lock"))
    return target


def _edit_log(folder: Path, edit) -> None:
    lines = (folder / "can.log").read_text().splitlines(keepends=True)
    (folder / "can.log").write_text("".join(edit(lines)))


def _garble(lines: list[str]) -> list[str]:
    """Every 5th frame with one data nibble changed (still a valid candump line)."""
    out = []
    for i, line in enumerate(lines):
        head, _, rest = line.partition("#")
        if i % 5 == 0 and rest:
            nibble = "0" if rest[0] != "0" else "F"
            line = f"{head}#{nibble}{rest[1:]}"
        out.append(line)
    return out


def _shuffle(lines: list[str]) -> list[str]:
    import random

    out = list(lines)
    random.Random(3).shuffle(out)
    return out


def _summary_edit(folder: Path, text: str) -> None:
    (folder / "summary.json").write_text(text)


DEEP = '{"metrics": ' + "[" * 100000 + "]" * 100000 + "}"
READ_INPUTS = [  # (command, how the copy of the run is spoiled, what the one line must say)
    ("export", lambda f: _edit_log(f, lambda _: []), "holds no frame"),
    ("export", lambda f: _edit_log(f, _shuffle), "not in the order they were recorded"),
    ("export", lambda f: _edit_log(f, _garble), "the log was cut, garbled or edited"),
    ("report", lambda f: _edit_log(f, lambda _: []), "holds no frame"),
    ("report", lambda f: _summary_edit(f, DEEP), "nested too deep"),
    ("compare", lambda f: _summary_edit(f, DEEP), "nested too deep"),
    ("compare", lambda f: _summary_edit(f, '{"metrics": "oops"}'), "metrics: 'oops' is not"),
    (
        "compare",
        lambda f: _summary_edit(f, '{"outcome": "pass", "metrics": {"final_error_mm": "x"}}'),
        "metrics.final_error_mm: 'x' is not a number or null",
    ),
    ("compare", lambda f: _summary_edit(f, '{"outcome": "pass"}'), "has no metrics table"),
]


@pytest.mark.parametrize(("command", "spoil", "says"), READ_INPUTS)
def test_a_spoiled_run_folder_is_one_line(
    forks: CommandForks, a_run: Path, tmp_path: Path, command: str, spoil, says: str
) -> None:
    bad = _copy(a_run, tmp_path, "bad")
    spoil(bad)
    argv = {
        "export": ["export", str(bad), "-o", str(tmp_path / "x.csv")],
        "report": ["report", str(bad), "-o", str(tmp_path / "rep")],
        "compare": ["compare", str(a_run), str(bad), "--no-report"],
    }[command]
    assert says in _one_line(forks.run("bench", *argv))
    assert not (tmp_path / "x.csv").exists()


def test_an_untouched_run_folder_exports_and_compares(
    forks: CommandForks, a_run: Path, tmp_path: Path
) -> None:
    copy = _copy(a_run, tmp_path, "copy")
    assert forks.run("bench", "export", str(copy), "-o", str(tmp_path / "x.csv")).returncode == 0
    assert len((tmp_path / "x.csv").read_text().splitlines()) > 10
    same = forks.run("bench", "compare", str(a_run), str(copy), "--no-report")
    assert same.returncode == 0, same.stderr


def test_compare_refuses_a_tolerance_of_no_metric(forks: CommandForks, a_run: Path) -> None:
    proc = forks.run("bench", "compare", str(a_run), str(a_run), "--tolerance", "nosuch=1")
    line = _one_line(proc)
    assert "'nosuch' is not a metric compare judges; valid:" in line and "final_error_mm" in line
    ok = forks.run(
        "bench", "compare", str(a_run), str(a_run), "--tolerance", "final_error_mm=1", "--no-report"
    )
    assert ok.returncode == 0


def test_runs_lists_a_deeply_nested_summary_as_one_line(
    forks: CommandForks, a_run: Path, tmp_path: Path
) -> None:
    root = tmp_path / "runs"
    root.mkdir()
    _summary_edit(_copy(a_run, root, "deep"), DEEP)
    _copy(a_run, root, "good")
    proc = forks.bench("runs", str(root))
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    rows = {line.split()[-1]: line for line in proc.stdout.splitlines()[1:]}
    assert "(not JSON summary)" in rows["deep"] and "pass" in rows["good"], proc.stdout
