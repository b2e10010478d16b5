"""No command imports what it does not use: ``bench run`` without a recording or a report, the
other commands, and what a campaign's Dask worker loads to unpickle its cells. Each in a fresh
interpreter, reading its ``sys.modules`` at the end."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import env

#: what only a recording, a report, a campaign or a table needs
HEAVY = ("rerun", "matplotlib", "distributed", "dask", "pandas", "pyarrow", "tqdm")


def _modules(code: str, tmp_path: Path) -> set[str]:
    """The modules a fresh interpreter has loaded after running ``code``."""
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))",
        ],
        capture_output=True,
        text=True,
        timeout=200,
        env=env(),
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return set(json.loads(done.stdout.splitlines()[-1]))


def _bench(args: list[str], tmp_path: Path) -> set[str]:
    """The modules ``bench ARGS`` (which must exit 0 or 1) has loaded when it returns."""
    code = (
        "import sys\nfrom bench.cli import main\n"
        f"sys.argv = ['bench', *{args!r}]\ncode = main()\nassert code in (0, 1), code"
    )
    return _modules(code, tmp_path)


def _top(modules: set[str], names: tuple[str, ...]) -> set[str]:
    return {m for m in modules if m.split(".")[0] in names}


def test_bench_run_without_recording_or_report_imports_neither(tmp_path: Path) -> None:
    out = str(tmp_path / "run")
    modules = _bench(["run", "exp1", "--no-rrd", "--no-report", "--quiet", "--out", out], tmp_path)
    assert "bench.run.runner" in modules and (tmp_path / "run" / "can.log").is_file()
    assert not _top(modules, HEAVY), sorted(_top(modules, HEAVY))[:10]
    assert not {m for m in modules if m.startswith("asammdf")}  # python-can's MF4, refused
    # nor the modules of the other commands
    others = ("bench.report", "bench.campaign", "bench.record.export", "bench.record.rebuild")
    assert not {m for m in modules if m.startswith(others)}, sorted(modules)


def test_bench_runs_and_version_import_no_bus_dbc_or_numpy(tmp_path: Path) -> None:
    for args in (["runs", str(tmp_path)], ["--version"]):
        modules = _bench(args, tmp_path)
        light = _top(modules, (*HEAVY, "numpy", "can", "cantools"))
        assert not light and "protocol.node" not in modules, (args, sorted(light))


def test_a_campaign_worker_unpickles_its_cells_without_the_bench_run_stack(
    tmp_path: Path,
) -> None:
    # what a Dask worker process imports to unpickle the campaign's worker plugin and a cell
    modules = _modules(
        "import bench.campaign.dask_fanout, bench.campaign.cell, bench.campaign.cells",
        tmp_path,
    )
    assert "bench.campaign.cells" in modules
    unused = {"protocol.node", "protocol.dbc", "controller.cli", "rig_emulator.cli"}
    assert not unused & modules, sorted(unused & modules)
    assert not _top(modules, ("cantools", "can", "matplotlib", "rerun", "pyarrow"))


def _commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


@pytest.mark.parametrize("command", ["report", "compare", "record", "export", "reproduce"])
def test_a_module_command_parses_as_in_the_full_parser(command: str) -> None:
    from bench.cli import build_parser

    full, alone = _commands(build_parser()), _commands(build_parser(command))
    assert list(alone) == [command]
    assert alone[command].format_help() == full[command].format_help()


def test_the_command_is_the_first_word_that_is_not_an_option_of_bench() -> None:
    from bench.cli import command_of

    assert command_of(["run", "exp1"]) == "run"
    assert command_of(["-v", "--log-level", "info", "campaign", "x.toml"]) == "campaign"
    assert command_of(["--log-level", "run", "report"]) == "report"  # "run" was the level
    assert command_of(["--help", "run"]) is None and command_of(["nosuch"]) is None
    assert command_of(["--version"]) == "" and command_of([]) is None
