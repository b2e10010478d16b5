"""Rows of a campaign from exit codes and summaries (old and new shape), JUnit, exit codes."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pyarrow.parquet as pq

from bench.campaign.cell import CellOutput
from bench.campaign.cells import expand
from bench.campaign.file import parse_campaign
from bench.campaign.results import (
    exit_code,
    judge_output,
    make_row,
    read_summary,
    write_junit,
    write_tables,
)

SPEC = expand(parse_campaign('name = "u"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n'))[0]
OLD = {
    "verdict": "fail",
    "failures": ["final_error_mm 0.3 > 0.2 mm"],
    "metrics": {"final_error_mm": 0.3, "settle_time_s": None, "bound_switches": 2},
}
NEW = {
    "outcome": "error",
    "reasons": ["the rig was silent for 5 s"],
    "metrics": {"final_error_mm": None},
}


def output(
    code: int | None, summary: dict | None, *, timed_out: bool = False, log: str = ""
) -> CellOutput:
    return CellOutput(
        cell_id=SPEC.cell_id,
        exit_code=code,
        timed_out=timed_out,
        summary=summary,
        wall_s=1.5,
        worker="w",
        pid=1,
        log_tail=log,
        folder_zip=b"",
    )


def test_read_summary_takes_both_shapes() -> None:
    assert read_summary(OLD) == (
        "fail",
        ["final_error_mm 0.3 > 0.2 mm"],
        {"final_error_mm": 0.3, "settle_time_s": None, "bound_switches": 2.0},
    )
    assert read_summary(NEW) == ("error", ["the rig was silent for 5 s"], {"final_error_mm": None})
    assert read_summary({"verdict": "running", "failures": []})[0] is None
    assert read_summary(None) == (None, [], {})


def test_the_exit_code_decides_and_the_summary_explains() -> None:
    assert judge_output(SPEC, output(0, {"verdict": "pass", "failures": []})) == ("pass", [])
    assert judge_output(SPEC, output(1, OLD)) == ("fail", ["final_error_mm 0.3 > 0.2 mm"])
    assert judge_output(SPEC, output(3, NEW)) == ("error", ["the rig was silent for 5 s"])
    assert judge_output(SPEC, output(2, None, log="x\nbench: error: bad law\n")) == (
        "config-error",
        ["no summary.json; bench: error: bad law"],
    )
    outcome, reasons = judge_output(SPEC, output(-9, {"verdict": "running"}, log="step 3\n"))
    assert (outcome, reasons) == (
        "error",
        ["the bench run died by signal SIGKILL; its last words: step 3"],
    )
    outcome, reasons = judge_output(
        SPEC, output(-2, {"verdict": "fail", "failures": ["x"]}, timed_out=True)
    )
    assert outcome == "error"
    assert reasons[0].startswith(f"the cell ran past its timeout of {SPEC.timeout_s:g} s")
    assert reasons[1:] == ["x"]


def test_exit_code_of_a_campaign() -> None:
    assert exit_code([{"outcome": "pass"}] * 3) == 0
    assert exit_code([{"outcome": "pass"}, {"outcome": "fail"}]) == 1
    assert exit_code([{"outcome": "fail"}, {"outcome": "error"}]) == 3
    assert exit_code([{"outcome": "pass"}, {"outcome": "config-error"}]) == 3


def test_tables_and_junit(tmp_path: Path) -> None:
    rows = [
        make_row(SPEC, output(1, OLD), attempts=1),
        make_row(SPEC, output(-9, None, log="boom"), attempts=2),
        make_row(
            SPEC,
            output(
                0,
                {
                    "outcome": "pass",
                    "reasons": [],
                    "metrics": {"final_error_mm": 0.1, "new_metric": 4},
                },
            ),
            attempts=1,
        ),
    ]
    rows[1]["cell"], rows[2]["cell"] = "b", "c"
    parquet, csv_path = write_tables(rows, tmp_path)
    table = pq.read_table(parquet).to_pylist()
    assert [r["outcome"] for r in table] == ["fail", "error", "pass"]
    assert [r["final_error_mm"] for r in table] == [0.3, None, 0.1]
    assert table[2]["new_metric"] == 4.0 and table[0]["new_metric"] is None
    assert table[1]["attempts"] == 2
    assert csv_path.read_text().splitlines()[0].startswith("cell,scenario,controller,seed")
    suite = ET.parse(write_junit(rows, tmp_path, "u")).getroot().find("testsuite")
    assert suite is not None
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("3", "1", "1")
    cases = suite.findall("testcase")
    failure = cases[0].find("failure")
    assert failure is not None and failure.get("message") == "final_error_mm 0.3 > 0.2 mm"
    error = cases[1].find("error")
    assert error is not None and "signal SIGKILL" in (error.get("message") or "")
    assert cases[2].find("failure") is None and cases[2].find("error") is None
