"""Whatever a user's law does, the bench survives and names it: a recorded DUT fault.

Every misbehaving law of ``tests/controller/misbehaving_laws.py`` runs through a real bench run,
on the in-process ``virtual`` bus (where a law's ``os._exit`` would end this very test process
if the law ran here) and over zenoh between processes.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.run.runner import RunOptions, run_scenario
from bench.scenario.load import parse_scenario
from tests.support import scenario_toml

SHORT = parse_scenario(
    scenario_toml(
        "user-law",
        duration_s=2.0,
        position_mm=199.5,
        start_mm=205.0,
        load_kN=300.0,
        final_error_mm_max=None,
    ),
    "user-law.toml",
)
LAWS = "tests.controller.misbehaving_laws"
CASES = {  # law -> the DUT fault the bench must record
    "Raises": "InternalError",
    "ReturnsNaN": "InternalError",
    "ReturnsInf": "InternalError",
    "ReturnsHuge": "InternalError",
    "ReturnsGarbage": "InternalError",
    "Exits": "InternalError",
    "EatsMemory": "InternalError",
    "Sleeps": "ComputeOverrun",
    "Spins": "ComputeOverrun",
}


def _run(tmp_path: Path, law: str, bus: str):  # type: ignore[no-untyped-def]
    return run_scenario(
        SHORT, RunOptions(controller=f"{LAWS}:{law}", bus=bus, out=tmp_path / law, record_rrd=False)
    )


def _verdict(summary: dict) -> tuple[str, list[str]]:
    outcome = summary.get("outcome", summary.get("verdict"))
    return str(outcome), list(summary.get("reasons", summary.get("failures", [])))


@pytest.mark.parametrize("law", sorted(CASES))
def test_a_misbehaving_law_is_a_dut_fault_on_the_virtual_bus(tmp_path: Path, law: str) -> None:
    result = _run(tmp_path, law, "virtual")
    outcome, reasons = _verdict(result.summary)
    assert outcome == "fail" and result.exit_code == 1, reasons
    assert any(f"the controller latched Fault ({CASES[law]})" in r for r in reasons), reasons
    assert result.summary["steps"] > 3  # the run went on after the fault, the bench recorded it


def test_a_well_behaved_user_law_that_prints_passes(tmp_path: Path) -> None:
    result = _run(tmp_path, "Prints", "virtual")
    _, reasons = _verdict(result.summary)
    assert not any("latched Fault" in r for r in reasons), reasons


@pytest.mark.slow
@pytest.mark.parametrize("law", ["Raises", "Exits", "Sleeps"])
def test_a_misbehaving_law_is_a_dut_fault_between_processes(tmp_path: Path, law: str) -> None:
    result = _run(tmp_path, law, "zenoh")
    outcome, reasons = _verdict(result.summary)
    assert outcome == "fail" and result.exit_code == 1, reasons
    assert any(f"the controller latched Fault ({CASES[law]})" in r for r in reasons), reasons
    log = (result.folder / "controller.log").read_text()
    words = {
        "Raises": "ZeroDivisionError: the user's law divided by zero",
        "Exits": "its process ended (exit code 3)",
        "Sleeps": "the budget is one period",
    }
    assert words[law] in log  # the controller says what the law did


def test_a_law_that_dies_while_starting_is_the_duts_failure(tmp_path: Path) -> None:
    result = _run(tmp_path, "FailsToStart", "virtual")
    outcome, reasons = _verdict(result.summary)
    assert outcome == "fail" and result.exit_code == 1, reasons
    assert any("the controller process died (exit code 1)" in r for r in reasons), reasons
