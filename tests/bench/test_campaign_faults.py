"""Cells that fail, crash or hang: each is one row with its outcome, and the exit code says so.

Real LocalClusters, real ``bench run`` subprocesses.
"""

from __future__ import annotations

import csv
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from bench.campaign.cell import read_json
from tests.bench.campaign_support import CRASH_LAW, KILL_WORKER_LAW, bench, scenario_toml

pytestmark = pytest.mark.slow  # real LocalClusters, a cell that hangs 10 s


def _campaign(
    folder: Path, name: str, scenarios: list[str], controllers: list[str], mode: str = "lockstep"
) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(
        f'name = "{name}"\nscenarios = {scenarios!r}\ncontrollers = {controllers!r}\n'
        f'mode = "{mode}"\nrrd = false\ncell_timeout_s = 300\n'.replace("'", '"')
    )
    return path


def _rows(out: Path) -> dict[str, dict[str, str]]:
    with (out / "results.csv").open() as f:
        return {row["cell"]: row for row in csv.DictReader(f)}


def _scenarios(folder: Path) -> None:
    (folder / "tiny.toml").write_text(scenario_toml("tiny"))
    (folder / "tight.toml").write_text(scenario_toml("tight", final_error_mm_max=0.001))
    (folder / "long.toml").write_text(scenario_toml("long", duration_s=86400.0))


def test_pass_fail_and_crash_cells_are_rows_and_the_exit_is_3(tmp_path: Path) -> None:
    _scenarios(tmp_path)
    path = _campaign(tmp_path, "faulty", ["tiny.toml", "tight.toml"], ["pid", CRASH_LAW])
    out = tmp_path / "out"
    done = bench("campaign", str(path), "--out", str(out), "--workers", "2")
    assert done.returncode == 3, done.stdout + done.stderr  # errors: 3 (a fail alone is 1)
    assert "4 cells: 1 pass, 1 fail, 2 error" in done.stdout
    rows = _rows(out)
    crash = CRASH_LAW.replace(":", "_")
    assert {cell: row["outcome"] for cell, row in rows.items()} == {
        "tiny__pid__nominal__seed0": "pass",
        "tight__pid__nominal__seed0": "fail",
        f"tiny__{crash}__nominal__seed0": "error",
        f"tight__{crash}__nominal__seed0": "error",
    }
    assert "final_error_mm" in rows["tight__pid__nominal__seed0"]["reasons"]
    assert rows[f"tiny__{crash}__nominal__seed0"]["reasons"].startswith(
        "the bench run died by signal SIGKILL"
    )
    assert rows[f"tiny__{crash}__nominal__seed0"]["exit_code"] == "-9"
    suite = ET.parse(out / "junit.xml").getroot().find("testsuite")
    assert suite is not None
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("4", "1", "2")
    report = (out / "report.html").read_text()
    assert "1/1 100%" in report and "0/1 0% (1 could not run)" in report
    # a crashed cell keeps what its run left: the log says how far it got
    log = out / "runs" / f"tiny__{crash}__nominal__seed0" / "campaign-cell.log"
    assert "bench run" in log.read_text()


def test_a_cell_past_its_timeout_is_stopped_with_its_process_group(tmp_path: Path) -> None:
    _scenarios(tmp_path)
    # realtime: the hung cell waits on the wall clock instead of spinning a core for 10 s
    path = _campaign(tmp_path, "hang", ["long.toml"], ["pid"], mode="realtime")
    out = tmp_path / "out"
    done = bench(
        "campaign", str(path), "--out", str(out), "--workers", "1", "--cell-timeout-s", "10"
    )
    assert done.returncode == 3, done.stdout + done.stderr
    (hung,) = _rows(out).values()
    assert hung["outcome"] == "error"
    assert hung["reasons"].startswith("the cell ran past its timeout of 10 s")
    record = read_json(out / "runs" / "long__pid__nominal__seed0" / "cell.json")
    assert record is not None and isinstance(record["pid"], int)
    assert not Path(f"/proc/{record['pid']}").exists()
    assert not _group_alive(record["pid"])
    # the bench got SIGINT first and wrote what it had: the run folder is readable, and it says
    # the run was stopped from outside part way, not that it ended
    summary = read_json(out / "runs" / "long__pid__nominal__seed0" / "summary.json")
    assert summary is not None and summary["scenario"] == "long"
    assert summary["interrupted"] is True and summary["outcome"] == "error"
    assert any("interrupted by the user (SIGINT)" in r for r in summary["reasons"]), summary
    assert summary["steps"] < 86400.0 / 0.08  # of the 1 080 001 it was to run


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_cell_that_kills_every_worker_it_runs_on_is_one_error_row(tmp_path: Path) -> None:
    _scenarios(tmp_path)
    path = _campaign(tmp_path, "killer", ["tiny.toml"], [KILL_WORKER_LAW, "pid"])
    out = tmp_path / "out"
    done = bench("campaign", str(path), "--out", str(out), "--workers", "1")
    assert done.returncode == 3, done.stdout + done.stderr
    rows = _rows(out)
    killer = rows[f"tiny__{KILL_WORKER_LAW.replace(':', '_')}__nominal__seed0"]
    assert killer["outcome"] == "error"
    assert killer["reasons"].startswith(
        "could not run: the Dask workers given this cell kept dying"
    )
    assert killer["attempts"] == "3"  # the LocalCluster allows 2 failures, the nanny restarts
    # the campaign went on on the restarted worker
    assert rows["tiny__pid__nominal__seed0"]["outcome"] == "pass", rows["tiny__pid__nominal__seed0"]
    assert (out / "runs" / killer["cell"] / "cell.json").is_file()
