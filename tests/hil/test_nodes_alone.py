"""A node alone on the bus, the test playing every other part (the plugin's node fixtures)."""

from __future__ import annotations

import time

from protocol import codec
from protocol.bus import open_bus

DB = codec.load()


def _expect(bus, rx: codec.Receiver, name: str, within_s: float, **signals) -> codec.Decoded:
    deadline = time.monotonic() + within_s
    seen = None
    while time.monotonic() < deadline:
        msg = bus.recv(0.05)
        d = rx.accept(msg) if msg is not None else None
        if d is not None and d.name == name:
            seen = d
            if all(d.signals.get(k) == v for k, v in signals.items()):
                return d
    raise AssertionError(f"no {name} with {signals} within {within_s} s; last seen: {seen}")


def test_the_rig_answers_benchsync_with_feedback_at_its_start_position(hil_rig) -> None:
    tx, rx = codec.Transmitter(), codec.Receiver()
    with open_bus(hil_rig.bus, role="bench") as bus:
        _expect(bus, rx, "Heartbeat_Rig", 30.0)  # up and idle
        bus.send(
            tx.message(
                "BenchSync",
                {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 0, "Period": 80.0},
            )
        )
        fb = _expect(bus, rx, "RigFeedback", 5.0, Step=0)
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
        _expect(bus, rx, "Heartbeat_Controller", 30.0)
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
        cmd = _expect(bus, rx, "ThrustCmd", 5.0, Step=0)
        assert cmd.signals["ThrustEnable"] == 1 and 0.0 < cmd.signals["ThrustPressure"] <= 40.0
        bus.send(
            tx.message(
                "BenchSync",
                {"RunMode": "Lockstep", "SyncCommand": "Stop", "Step": 1, "Period": 80.0},
            )
        )
