"""The CAN node, frame by frame (no bus): commands, diagnostics, heartbeat and interlocks.

Length: one test per documented behaviour of the node, sharing the frame helpers at the top.
"""

from __future__ import annotations

import threading

import can
import pytest

from controller.api import Command, Diagnostics
from controller.config import load_config
from controller.node import ControllerNode, full_step, run
from controller.registry import build_loop
from protocol import codec
from protocol.node import STOPPED_BY_BENCH

T = 0.08


class Peer:
    """The bench and the rig as seen by the controller: encodes their frames, decodes replies."""

    def __init__(self) -> None:
        self.tx = codec.Transmitter()
        self.rx = codec.Receiver(names={"ThrustCmd", "ControllerDiag", "Heartbeat_Controller"})

    def setpoint(self, run: int = 1, speed_mm_s: float = 1.0, start_mm: float = 205.0):
        return self.tx.message(
            "OperatorSetpoint",
            {"RunRequest": run, "DesiredSpeed": speed_mm_s, "StartPosition": start_mm},
        )

    def sync(self, k: int, mode: str = "Lockstep", command: str = "Run"):
        return self.tx.message(
            "BenchSync", {"RunMode": mode, "SyncCommand": command, "Step": k, "Period": T * 1e3}
        )

    def feedback(self, k: int, pos_mm: float, state: str = "Running"):
        return self.tx.message(
            "RigFeedback",
            {
                "RigState": state,
                "Step": codec.step16(k),
                "EncoderPosition": pos_mm,
                "EndStopRetracted": 0,
                "EndStopExtended": 0,
                "ThrustActive": 1,
            },
        )

    def decode(self, msgs: list[can.Message]) -> list[codec.Decoded]:
        out = [self.rx.accept(m) for m in msgs]
        assert all(d is not None for d in out)
        return out  # type: ignore[return-value]


def _node(law: str = "lugre-tuned", rig: str = "lab") -> ControllerNode:
    cfg = load_config(rig)
    return ControllerNode(build_loop(law, cfg), cfg.group_mask, period_s=cfg.period_s)


def _step(
    node: ControllerNode,
    peer: Peer,
    k: int,
    pos_mm: float,
    state: str = "Running",
    now: float | None = None,
) -> tuple[list[codec.Decoded], list[codec.Decoded]]:
    now = k * T if now is None else now
    on_sync = peer.decode(node.on_frame(peer.sync(k), now))
    on_fb = peer.decode(node.on_frame(peer.feedback(k, pos_mm, state), now + 1e-3))
    return on_sync, on_fb


def _thrust(frames: list[codec.Decoded]) -> dict:
    (cmd,) = [f for f in frames if f.name == "ThrustCmd"]
    return cmd.signals


def test_heartbeat_before_any_sync() -> None:
    node, peer = _node(), Peer()
    (hb,) = peer.decode(node.poll(0.0))
    assert hb.name == "Heartbeat_Controller" and hb.signals["NodeState"] == "Ready"
    assert node.poll(0.01) == []  # once per period
    assert len(node.poll(0.1)) == 1


def test_feedback_k_gets_thrust_k_then_the_six_diagnostics() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    on_sync, on_fb = _step(node, peer, 0, 199.5)
    assert [f.name for f in on_sync] == ["Heartbeat_Controller"]
    assert [f.name for f in on_fb] == ["ThrustCmd"] + ["ControllerDiag"] * 6
    cmd = on_fb[0].signals
    assert cmd["ThrustEnable"] == 1 and cmd["Step"] == 0 and cmd["GroupMask"] == 1
    assert 0.0 < cmd["ThrustPressure"] <= 31.5
    muxes = [f.signals["DiagMux"] for f in on_fb[1:]]
    assert muxes == ["Trajectory", "Errors", "Forces", "Friction", "Parameters", "State"]
    diag = {k: v for f in on_fb[1:] for k, v in f.signals.items()}
    assert diag["DesiredPosition"] == pytest.approx(205.0)
    assert diag["PositionError"] == pytest.approx(-5.5)
    # thrust (kN) and pressure (MPa) agree through the piston area
    area = load_config("lab").thrust_area_m2
    assert diag["ThrustForce"] * 1e3 == pytest.approx(cmd["ThrustPressure"] * 1e6 * area, rel=1e-3)
    assert node.state == "Running"


def test_machine_commands_all_four_groups() -> None:
    node, peer = _node("lugre-tuned", "machine"), Peer()
    node.on_frame(peer.setpoint(start_mm=10.0), 0.0)
    _, on_fb = _step(node, peer, 0, 0.0)
    assert _thrust(on_fb)["GroupMask"] == 15


def test_not_running_answers_enable_0() -> None:
    node, peer = _node(), Peer()
    _, on_fb = _step(node, peer, 0, 199.5)  # no set-point yet
    cmd = _thrust(on_fb)
    assert (cmd["ThrustEnable"], cmd["ThrustPressure"]) == (0, 0.0)
    assert len(on_fb) == 1


def test_stale_feedback_stops_commanding_after_3_periods() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    _step(node, peer, 0, 199.5)
    for k in (1, 2, 3):  # feedback 1, 2 missing: still within 3 periods
        (hb,) = peer.decode(node.on_frame(peer.sync(k), k * T))
        assert hb.signals["NodeState"] == "Running"
    (hb,) = peer.decode(node.on_frame(peer.sync(4), 4 * T))  # feedback 1-3 missing
    assert (hb.signals["NodeState"], hb.signals["Reason"]) == ("Fault", "FeedbackStale")
    _, on_fb = _step(node, peer, 5, 200.0)  # feedback comes back: still no command
    assert _thrust(on_fb)["ThrustEnable"] == 0
    node.on_frame(peer.setpoint(run=1), 6 * T)  # RunRequest still 1: latched
    _, on_fb = _step(node, peer, 6, 200.0)
    assert _thrust(on_fb)["ThrustEnable"] == 0
    node.on_frame(peer.setpoint(run=0), 7 * T)
    node.on_frame(peer.setpoint(run=1), 7 * T)
    _, on_fb = _step(node, peer, 7, 200.0)
    assert _thrust(on_fb)["ThrustEnable"] == 1 and node.state == "Running"


def test_rig_safe_stop_latches_until_the_operator_asks_again() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    for k in range(3):
        _step(node, peer, k, 199.5 + 0.1 * k)
    _, on_fb = _step(node, peer, 3, 199.8, state="SafeStop")
    assert _thrust(on_fb)["ThrustEnable"] == 0
    (hb,) = peer.decode(node.on_frame(peer.sync(4), 4 * T))
    assert (hb.signals["NodeState"], hb.signals["Reason"]) == ("SafeStop", "RigSafeStop")
    _, on_fb = _step(node, peer, 5, 199.8, state="SafeStop")
    assert _thrust(on_fb)["ThrustEnable"] == 0
    node.on_frame(peer.setpoint(run=0), 6 * T)
    _, on_fb = _step(node, peer, 6, 199.8, state="SafeStop")
    assert _thrust(on_fb)["ThrustEnable"] == 0  # RunRequest 0: enable 0 (arms the rig's release)
    node.on_frame(peer.setpoint(run=1), 7 * T)
    _, on_fb = _step(node, peer, 7, 199.8, state="SafeStop")
    assert _thrust(on_fb)["ThrustEnable"] == 1  # the rig leaves safe-stop on this 0 -> 1


def test_safe_stop_before_the_first_enabled_command_does_not_latch() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    _, on_fb = _step(node, peer, 0, 199.5, state="SafeStop")
    assert _thrust(on_fb)["ThrustEnable"] == 1


def test_steps_wrap_at_16_bits() -> None:
    assert full_step(1, 65537) == 65537
    assert full_step(65535, 65537) == 65535
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    _, on_fb = _step(node, peer, 65537, 199.5)
    assert _thrust(on_fb)["Step"] == 1
    assert {f.signals["DiagStep"] for f in on_fb[1:]} == {65537 % 16}
    assert node.last_output is not None
    assert node.last_output.measurement.t_s == pytest.approx(65537 * T)


def test_old_or_repeated_feedback_is_dropped() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    _step(node, peer, 0, 199.5)
    node.on_frame(peer.sync(1), T)
    node.on_frame(peer.feedback(1, 199.5), T)
    assert node.on_frame(peer.feedback(0, 199.5), T) == []  # old step: dropped and counted
    assert node.rejected_extra == 1


def test_corrupt_frames_are_dropped_and_counted_in_the_heartbeat() -> None:
    node, peer = _node(), Peer()
    bad = peer.setpoint()
    bad.data = bytearray(bad.data)
    bad.data[0] ^= 0xFF
    assert node.on_frame(bad, 0.0) == []
    (hb,) = peer.decode(node.on_frame(peer.sync(0), 0.0))
    assert hb.signals["CrcErrors"] == 1


def test_speed_change_applies_from_the_next_step_smoothly() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(speed_mm_s=1.0), 0.0)
    for k in range(376):
        if k == 375:
            node.on_frame(peer.setpoint(speed_mm_s=0.33), k * T)
        _, on_fb = _step(node, peer, k, 205.0 + k * T)
    diag = {k: v for f in on_fb[1:] for k, v in f.signals.items()}
    assert diag["DesiredPosition"] == pytest.approx(235.0, abs=1e-4)  # 30 s: the change starts
    ramp = load_config("lab").trajectory.speed_ramp_s  # 0: a step in speed, else a blend
    assert diag["DesiredSpeed"] == pytest.approx(0.33 if ramp == 0 else 1.0, abs=1e-4)


def test_realtime_wall_clock_fallback() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    node.on_frame(peer.sync(0, mode="Realtime"), 0.0)
    node.on_frame(peer.feedback(0, 199.5), 0.001)
    node.poll(0.2)
    assert node.state == "Running"
    out = peer.decode(node.poll(0.3))  # no sync, no feedback for > 3 periods of wall clock
    assert node.state == "Fault" and node.reason == "FeedbackStale"
    assert out and out[0].signals["NodeState"] == "Fault"


class _Broken:
    name = "broken"

    def initial_state(self, m, r):
        return 0

    def step(self, s, m, r):
        if s >= 2:
            raise ZeroDivisionError("boom")
        return s + 1, Command(1e5, Diagnostics(load_estimate_N=1e30))


def test_a_failing_law_faults_the_node_and_stops_the_thrust() -> None:
    cfg = load_config("lab")
    loop = build_loop("pid", cfg)
    loop.law = _Broken()
    node, peer = ControllerNode(loop, 1), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    _, on_fb = _step(node, peer, 0, 199.5)
    assert _thrust(on_fb)["ThrustEnable"] == 1
    assert node.clipped_diagnostics == 1  # 1e30 N does not fit the DBC: clipped, counted
    _step(node, peer, 1, 199.5)
    _, on_fb = _step(node, peer, 2, 199.5)
    assert _thrust(on_fb)["ThrustEnable"] == 0
    assert (node.state, node.reason) == ("Fault", "InternalError")
    assert "boom" in node.last_error


def test_bench_stop_ends_the_run_and_run_returns() -> None:
    peer = Peer()
    node = _node()
    bus_ctl = can.Bus(interface="virtual", channel="ctl_node_test", receive_own_messages=False)
    bus_peer = can.Bus(interface="virtual", channel="ctl_node_test", receive_own_messages=False)
    stop = threading.Event()
    result: list[str] = []
    thread = threading.Thread(
        target=lambda: result.append(run(bus_ctl, node, stop, exit_on_stop=True, poll_s=0.01))
    )
    thread.start()
    try:
        bus_peer.send(peer.setpoint())
        bus_peer.send(peer.sync(0))
        bus_peer.send(peer.feedback(0, 199.5))
        got = []
        while not any(d.name == "ThrustCmd" for d in got):
            msg = bus_peer.recv(timeout=5.0)
            assert msg is not None, "no ThrustCmd from the node"
            d = peer.rx.accept(msg)
            if d is not None:
                got.append(d)
        bus_peer.send(peer.sync(1, command="Stop"))
        thread.join(timeout=5.0)
        assert not thread.is_alive() and result == [STOPPED_BY_BENCH]
        assert node.state == "Ready" and node.reason == "Stopped"
    finally:
        stop.set()
        thread.join(timeout=5.0)
        bus_ctl.shutdown()
        bus_peer.shutdown()


def test_feedback_that_overtakes_its_sync_is_answered_on_the_sync_with_its_setpoint() -> None:
    """On zenoh RigFeedback(k) can arrive before BenchSync(k) and the set-point sent before it."""
    (ordered, a), (overtaken, b) = (_node(), Peer()), (_node(), Peer())
    for node, peer in ((ordered, a), (overtaken, b)):
        node.on_frame(peer.setpoint(speed_mm_s=1.0), 0.0)
        for k in range(3):
            _step(node, peer, k, 199.5 + 0.1 * k)
    _, expected = _step(ordered, a, 3, 199.8)
    assert overtaken.on_frame(b.feedback(3, 199.8), 3 * T) == []  # held: its sync is not here
    answer = b.decode(overtaken.on_frame(b.sync(3), 3 * T + 1e-3))
    assert answer[0].name == "Heartbeat_Controller"
    assert _thrust(answer)["ThrustPressure"] == _thrust(expected)["ThrustPressure"]
    assert _thrust(answer)["Step"] == 3 and overtaken.rejected_extra == 0


def _status(frames: list[can.Message]) -> list[dict]:
    rx = codec.Receiver(names={"Status_Controller"})
    return [d.signals for d in (rx.accept(m) for m in frames) if d is not None]


def test_a_feedback_proven_lost_is_answered_by_a_status_without_a_command() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    for k in range(3):
        _step(node, peer, k, 199.5)
    node.on_frame(peer.sync(3), 3 * T)
    pressures = peer.tx.message(
        "RigPressures", {"Step": 3, "ThrustPressure": 5.0, "LoadPressure": 5.0}
    )
    out = node.on_frame(pressures, 3 * T + 1e-3)  # the rig answered 3: RigFeedback(3) was lost
    assert [s["Step"] for s in _status(out)] == [3] and len(out) == 1  # no ThrustCmd
    assert node.answered == 3
    late = node.on_frame(peer.feedback(3, 199.5), 3 * T + 2e-3)  # cannot come after; if it did
    assert late == []


def test_a_held_feedback_is_not_taken_for_lost() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    _step(node, peer, 0, 199.5)
    assert node.on_frame(peer.feedback(1, 199.5), T) == []  # overtook BenchSync(1): held
    status = peer.tx.message(
        "Status_Rig", {"RigState": "Running", "Step": 1, "EncoderPosition": 199.5, "Answered": 1}
    )
    assert node.on_frame(status, T + 1e-3) == []
    on_sync = peer.decode(node.on_frame(peer.sync(1), T + 2e-3))
    assert [f.name for f in on_sync][:2] == ["Heartbeat_Controller", "ThrustCmd"]


def test_a_waiting_controller_repeats_the_last_step_it_answered_in_lockstep() -> None:
    node, peer = _node(), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    _step(node, peer, 0, 199.5, now=10.0)
    assert _status(node.poll(10.01)) == []  # just answered: its answer is the proof
    repeats = [_status(node.poll(10.0 + 0.1 * i)) for i in range(1, 4)]
    assert all(r and r[0]["Step"] == 0 and r[0]["Answered"] == 1 for r in repeats), repeats


def _diag_node(diag_every: int) -> ControllerNode:
    cfg = load_config("lab")
    loop = build_loop("lugre-tuned", cfg)
    return ControllerNode(loop, cfg.group_mask, period_s=cfg.period_s, diag_every=diag_every)


def test_diag_every_5_sends_diagnostics_and_heartbeats_only_on_multiples_of_5() -> None:
    frames: dict[int, list[tuple[str, dict]]] = {}
    for every in (1, 5):
        node, peer = _diag_node(every), Peer()
        node.on_frame(peer.setpoint(), 0.0)
        diag_steps, hb_steps, commands = [], [], []
        for k in range(23):
            on_sync, on_fb = _step(node, peer, k, 199.5 + 0.01 * k)
            if [f.name for f in on_sync] == ["Heartbeat_Controller"]:
                hb_steps.append(k)
            else:
                assert on_sync == []
            names = [f.name for f in on_fb]
            assert names[0] == "ThrustCmd"
            if len(names) > 1:
                assert names[1:] == ["ControllerDiag"] * 6
                assert {f.signals["DiagStep"] for f in on_fb[1:]} == {k % 16}
                diag_steps.append(k)
            commands.append(on_fb[0].signals)
        wanted = list(range(0, 23, every))
        assert diag_steps == wanted
        assert hb_steps == sorted({*wanted, 1})  # and at once at 1: Ready became Running
        frames[every] = commands
    assert frames[5] == frames[1]  # the commands do not depend on the diagnostics' rate


def test_diag_every_still_sends_a_heartbeat_at_once_on_a_latch() -> None:
    node, peer = _diag_node(5), Peer()
    node.on_frame(peer.setpoint(), 0.0)
    for k in range(3):
        _step(node, peer, k, 199.5)
    on_sync, _ = _step(node, peer, 3, 199.5, state="SafeStop")  # latched after this feedback
    assert on_sync == []
    on_sync, _ = _step(node, peer, 4, 199.5, state="SafeStop")
    (hb,) = on_sync  # step 4 is no multiple of 5, but the state changed
    assert hb.signals["NodeState"] == "SafeStop" and hb.signals["Reason"] == "RigSafeStop"


@pytest.mark.parametrize("bad", [0, -2, 1.5])
def test_diag_every_must_be_a_positive_integer(bad: object) -> None:
    from protocol.errors import ConfigError

    cfg = load_config("lab")
    with pytest.raises(ConfigError, match="diag_every"):
        ControllerNode(build_loop("pid", cfg), cfg.group_mask, diag_every=bad)  # type: ignore[arg-type]
