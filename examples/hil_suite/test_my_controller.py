"""An example HIL suite to copy: your controller, the paper's experiments, faults, interlocks.

Run it against the emulated rig (once the bench is installed, pytest finds the plugin itself):

    pytest examples/hil_suite                         # virtual bus, lockstep: seconds
    pytest examples/hil_suite --hil-bus zenoh         # three OS processes per run
    pytest examples/hil_suite --hil-bus socketcan:can0 --hil-arm   # the real rig (armed!)

Replace CONTROLLER with your law (``mypackage.laws:MyLaw``, see docs/controller.md).
"""

from __future__ import annotations

import pytest

CONTROLLER = "lugre-tuned"


@pytest.mark.parametrize("scenario", ["exp1", "exp2"])
def test_tracks_the_papers_experiments(hil, scenario: str) -> None:
    run = hil.run(scenario, controller=CONTROLLER)
    assert run.verdict == "pass", run.failures
    assert run.metrics["settle_time_s"] <= 10.0
    assert run.metrics["final_error_mm"] <= 0.02


def test_holds_the_site_tolerance_when_commands_are_lost(hil) -> None:
    run = hil.run(
        "exp1",
        controller=CONTROLLER,
        faults={"bus": {"rule": [{"message": "ThrustCmd", "drop_rate": 0.05}]}},
    )
    assert not run.safety["safe_stop"]
    assert run.metrics["site_tolerance_time_s"] is not None


def test_rig_stops_safely_when_the_controller_falls_silent(hil) -> None:
    run = hil.run(
        "exp1",
        controller=CONTROLLER,
        expect={"safe_stop": True},
        faults={"bus": {"node": [{"node": "controller", "silent_after_frames": 700}]}},
    )
    assert run.verdict == "pass"  # the scenario expected the safe-stop
    assert run.safety["reason"] in ("CommandTimeout", "ControllerHeartbeatLost")


@pytest.mark.realtime
def test_answers_every_step_inside_its_period_in_real_time(hil) -> None:
    run = hil.run("exp1", controller=CONTROLLER, mode="realtime")
    assert run.verdict == "pass", run.failures
    # a command for every step before the step's period was over (the bench counts the others)
    assert run.summary["frames"]["missed_steps"] == 0
