"""A node alone on the bus, the test playing every other part (the plugin's node fixtures)."""

from __future__ import annotations

from bench.pytest_plugin import expect_frame
from protocol import codec
from protocol.bus import open_bus


def test_the_rig_answers_benchsync_with_feedback_at_its_start_position(hil_rig) -> None:
    tx, rx = codec.Transmitter(), codec.Receiver()
    with open_bus(hil_rig.bus, role="bench") as bus:
        expect_frame(bus, rx, "Heartbeat_Rig", 30.0)  # up and idle
        bus.send(
            tx.message(
                "BenchSync",
                {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 0, "Period": 80.0},
            )
        )
        fb = expect_frame(bus, rx, "RigFeedback", 5.0, Step=0)
        assert fb.signals["RigState"] == "Running"
        assert fb.signals["ThrustActive"] == 0  # no command yet: nothing drives the cylinders
        bus.send(
            tx.message(
                "BenchSync",
                {"RunMode": "Lockstep", "SyncCommand": "Stop", "Step": 1, "Period": 80.0},
            )
        )
    assert hil_rig.alive or hil_rig.node.poll() == 0


def test_the_controller_answers_feedback_with_a_bounded_thrust_command(hil_controller) -> None:
    tx, rx = codec.Transmitter(), codec.Receiver()
    with open_bus(hil_controller.bus, role="rig") as bus:
        expect_frame(bus, rx, "Heartbeat_Controller", 30.0)
        bus.send(
            tx.message(
                "OperatorSetpoint", {"RunRequest": 1, "DesiredSpeed": 1.0, "StartPosition": 205.0}
            )
        )
        bus.send(
            tx.message(
                "BenchSync",
                {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 0, "Period": 80.0},
            )
        )
        bus.send(
            tx.message(
                "RigFeedback",
                {
                    "RigState": "Running",
                    "Step": 0,
                    "EncoderPosition": 199.5,
                    "EndStopRetracted": 0,
                    "EndStopExtended": 0,
                    "ThrustActive": 0,
                },
            )
        )
        cmd = expect_frame(bus, rx, "ThrustCmd", 5.0, Step=0)
        assert cmd.signals["ThrustEnable"] == 1 and 0.0 < cmd.signals["ThrustPressure"] <= 40.0
        bus.send(
            tx.message(
                "BenchSync",
                {"RunMode": "Lockstep", "SyncCommand": "Stop", "Step": 1, "Period": 80.0},
            )
        )
