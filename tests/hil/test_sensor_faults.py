"""Sensor faults the bench finds from its own evidence, whatever the controller makes of them."""

from __future__ import annotations

import pytest


def test_a_stuck_encoder_fails_the_run_as_a_sensor_fault(hil) -> None:
    run = hil.run(
        "exp1",
        controller="lugre-tuned",
        record_rrd=False,
        faults={"rig": {"encoder": [{"kind": "stuck", "from_s": 20.0}]}},
    )
    assert run.outcome == "fail"
    sensor = [r for r in run.reasons if r.startswith("sensor fault")]
    assert len(sensor) == 1 and "the encoder is stuck" in sensor[0], run.reasons
    # found within about a second of the fault (12 steps frozen under a thrust no friction holds)
    first = int(sensor[0].split("from step ")[1].split()[0])
    assert 20.0 / 0.08 <= first <= 20.0 / 0.08 + 3


@pytest.mark.xdist_group("paper_runs")
def test_a_healthy_run_is_never_called_a_sensor_fault(paper_runs) -> None:
    for scenario in ("exp1", "exp2", "sim3"):
        run = paper_runs.get(scenario, "lugre-tuned")  # the runs of the paper suite
        assert not any(r.startswith("sensor fault") for r in run.reasons), (scenario, run.reasons)
