"""README's test command is what CI runs: `.ci/run` ends with exactly that command."""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEST_SENTENCE = "Set up and run the tests"
#: what CI runs after README's test command: the HIL suite on the zenoh bus, as README shows it
ZENOH_HIL = "CI=1 python3 -m pytest tests/hil --hil-bus zenoh"


def block_after(readme: str, sentence: str) -> str:
    """The first fenced block after ``sentence`` in README."""
    at = readme.find(sentence)
    assert at >= 0, f"README has no {sentence!r} sentence"
    block = re.search(r"```(?:bash|sh)?\n(.*?)```", readme[at:], re.S)
    assert block, f"no fenced block after {sentence!r}"
    return block.group(1)


def readme_test_command(readme: str) -> str:
    """The one command in the fenced block after README's "Set up and run the tests" sentence."""
    text = block_after(readme, TEST_SENTENCE)
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1, f"the test block should hold one command, it holds {lines}"
    return lines[0].strip()


def ci_commands(script: str) -> list[str]:
    """The commands of a shell script: its lines without comments, blank lines and set-up."""
    commands = []
    for raw in script.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        commands.append(line)
    return commands


def test_ci_runs_exactly_readmes_test_command() -> None:
    """`.ci/run` runs README's test command, then only README's zenoh HIL command."""
    readme = (REPO / "README.md").read_text()
    command = readme_test_command(readme)
    commands = ci_commands((REPO / ".ci" / "run").read_text())
    assert commands, ".ci/run runs nothing"
    assert command in commands, f".ci/run does not run README's {command!r}: {commands}"
    after = commands[commands.index(command) + 1 :]
    assert after == [ZENOH_HIL], f".ci/run runs {after!r} after README's test command"
    assert re.search(rf"^{re.escape(ZENOH_HIL)}\s", readme, re.M), f"README lacks {ZENOH_HIL!r}"


def test_ci_installs_with_the_constraints_file() -> None:
    command = readme_test_command((REPO / "README.md").read_text())
    match = re.search(r"pip install -c (\S+)", command)
    assert match, f"the test command installs without constraints: {command!r}"
    assert (REPO / match.group(1)).is_file(), f"{match.group(1)} does not exist"


def test_the_readers_find_a_changed_command() -> None:
    readme = f"x\n\n{TEST_SENTENCE}:\n\n```bash\npip install -e . && pytest\n```\n"
    script = "#!/usr/bin/env bash\nset -e\n# the command:\npip install -e . && pytest -x\n"
    assert readme_test_command(readme) == "pip install -e . && pytest"
    assert ci_commands(script)[-1] != readme_test_command(readme)


MAIN_SENTENCE = "Set up on a fresh machine and run the main job"


def readme_main_command(readme: str) -> str:
    """The bench command of the main job (after its ``pip install ... &&``)."""
    return block_after(readme, MAIN_SENTENCE).strip().split("&&")[-1].strip()


def using_it_runs(readme: str) -> list[tuple[str, int]]:
    """``(command, exit code)`` of each ``bench run`` line of "Using it" that states its exit code
    and runs in one process (the virtual bus, lockstep)."""
    out = []
    for line in block_after(readme, "## Using it").splitlines():
        command, _, comment = line.partition("#")
        said = re.search(r"exit (\d)", comment)
        if command.startswith("bench run") and said and "--bus" not in command:
            out.append((command.strip(), int(said.group(1))))
    return out


@pytest.mark.slow
def test_the_readmes_commands_end_as_it_says(tmp_path: Path) -> None:
    """The main job (the paper's law on exp1 over zenoh) passes, and every one-process
    ``bench run`` of "Using it" ends with the exit code its line states. (The realtime and
    real-bus lines are not run here: the realtime one takes 80 s of wall clock.)"""
    readme = (REPO / "README.md").read_text()
    main = readme_main_command(readme)
    assert main.startswith("python3 -m bench run exp1"), main
    cases = [(main.removeprefix("python3 -m "), 0), *using_it_runs(readme)]
    assert len(cases) >= 3, cases
    for i, (command, code) in enumerate(cases):
        argv = [*command.split()[1:], "--out", str(tmp_path / str(i)), "--no-rrd", "--no-report"]
        done = subprocess.run(
            [sys.executable, "-m", "bench", *argv, "--quiet"],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            env={**os.environ, "CI": "1"},
            timeout=300,
            check=False,
        )
        assert done.returncode == code, f"{command}: exit {done.returncode}\n{done.stdout[-800:]}"


def using_it_commands(readme: str) -> list[tuple[list[str], str]]:
    """``(argv after "bench", comment)`` of each ``bench`` line of "Using it"."""
    out = []
    for line in block_after(readme, "## Using it").splitlines():
        command, _, comment = line.partition("#")
        if command.startswith("bench "):
            out.append((shlex.split(command)[1:], comment.strip()))
    return out


def test_every_command_of_using_it_is_one_bench_takes_with_options_it_has() -> None:
    """Each ``bench`` line of "Using it" parses with bench's own parser (the command exists and
    takes those options), and every command bench has is shown there."""
    from bench.cli import build_parser
    from protocol.errors import ConfigError

    commands = using_it_commands((REPO / "README.md").read_text())
    assert len(commands) >= 10, commands
    for argv, _ in commands:
        parser = build_parser()
        try:
            parser.parse(argv)
        except SystemExit as done:  # --version
            assert done.code in (0, None), argv
        except ConfigError as err:
            pytest.fail(f"README's `bench {' '.join(argv)}`: {err}")
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    shown = {argv[0] for argv, _ in commands} | {
        argv[1] for argv, _ in commands if argv[0].startswith("-") and len(argv) > 1
    }
    missing = set(sub.choices) - shown - {"controller"}  # said beside `bench rig`
    assert not missing, f"README's 'Using it' shows no `bench {sorted(missing)}`"
    assert any("bench controller" in comment for _, comment in commands)


def test_using_it_counts_and_names_the_built_in_scenarios() -> None:
    from bench.scenario.load import builtin_names

    names = builtin_names()
    comment = next(c for argv, c in using_it_commands((REPO / "README.md").read_text())
                   if argv == ["scenarios"])  # fmt: skip
    words = {5: "five", 6: "six", 7: "seven", 8: "eight", 9: "nine", 10: "ten"}
    assert f"the {words.get(len(names), len(names))} built-in scenarios" in comment, comment
    assert all(re.search(rf"\b{re.escape(n)}\b", comment) for n in names), (names, comment)


def test_the_compare_line_says_where_the_report_goes(tmp_path: Path, monkeypatch) -> None:
    from bench.report.compare import default_out

    line = next(c for argv, c in using_it_commands((REPO / "README.md").read_text())
                if argv[:1] == ["compare"])  # fmt: skip
    said = re.search(r"report in (\S+?)/?$", line)
    assert said, line
    monkeypatch.chdir(tmp_path)
    out = default_out(Path("recordings/A"), Path("recordings/B"))
    assert out == tmp_path / said.group(1)
