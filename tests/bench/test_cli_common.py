"""What every ``bench`` command shares: --version, -v/--log-level, plain help, node names."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli import _node_log_options, build_parser, main
from bench.record.provenance import package_version

REPO = Path(__file__).resolve().parents[2]


def _bench(*argv: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "bench", *argv],
        capture_output=True, text=True, env=env, timeout=120, check=False,
    )  # fmt: skip


def test_version() -> None:
    done = _bench("--version")
    assert done.returncode == 0
    assert done.stdout.strip() == f"bench (shield-hil) {package_version()}"


@pytest.mark.parametrize("command", ["run", "scenarios", "runs"])
def test_every_command_takes_verbose_and_log_level(command: str) -> None:
    parser = build_parser()
    extra = ["exp1"] if command == "run" else []
    assert parser.parse_args([command, *extra, "-vv"]).verbose == 2
    assert parser.parse_args([command, *extra, "--log-level", "debug"]).log_level == "DEBUG"
    # given before the command, a command's own default does not undo it
    assert parser.parse_args(["--log-level", "info", command, *extra]).log_level == "INFO"
    assert parser.parse_args(["-v", command, *extra]).verbose == 1


def test_log_level_sets_the_projects_loggers_and_keeps_libraries_quiet(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    roots: list[object] = []
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: roots.append(kw["level"]))
    seen = []
    for argv in (["-v", "scenarios"], ["scenarios", "--log-level", "error"], ["scenarios"]):
        assert main(argv) == 0
        seen.append(logging.getLogger("bench").level)
    assert seen == [logging.INFO, logging.ERROR, logging.NOTSET]  # NOTSET: the root's WARNING
    assert roots == ["WARNING"] * 3  # matplotlib, numba, distributed... below -vvv: warnings
    assert main(["-vvv", "scenarios"]) == 0
    assert roots[-1] == "DEBUG" and logging.getLogger("bench").level == logging.DEBUG
    logging.getLogger("bench").setLevel(logging.NOTSET)


def test_a_bad_log_level_is_one_usage_error() -> None:
    done = _bench("--log-level", "loud", "scenarios")
    assert done.returncode == 2
    assert "invalid choice: 'LOUD'" in done.stderr and "Traceback" not in done.stderr


def test_help_is_plain_text() -> None:
    for argv in (["--help"], ["run", "--help"], ["runs", "--help"]):
        done = _bench(*argv)
        assert done.returncode == 0
        assert "``" not in done.stdout and ":func:" not in done.stdout, argv


@pytest.mark.parametrize("node", ["rig", "controller"])
def test_node_help_names_the_bench_command(node: str) -> None:
    done = _bench(node, "--help")
    assert done.returncode == 0
    assert done.stdout.startswith(f"usage: bench {node} ")


@pytest.mark.parametrize(
    "rest, level, expected",
    [
        (["--rig", "lab"], None, ["--rig", "lab"]),
        (["--rig", "lab"], "INFO", ["--rig", "lab", "--log-level", "INFO"]),
        (["-v", "--rig", "lab"], None, ["--rig", "lab", "--log-level", "INFO"]),
        (["-vv"], "INFO", ["--log-level", "DEBUG"]),
        (["--log-level", "ERROR"], "DEBUG", ["--log-level", "ERROR"]),
    ],
)
def test_node_log_options(rest: list[str], level: str | None, expected: list[str]) -> None:
    assert _node_log_options(rest, level) == expected
