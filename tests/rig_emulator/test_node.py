"""RigNode driven frame by frame (no bus, no sleeps): outputs, timing, watchdog, drops.

Length: one test per documented behaviour of the node, sharing the frame helpers at the top.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from protocol import codec
from rig_emulator import plant
from rig_emulator.node import RigNode
from rig_emulator.params import load_rig

from .conftest import Peers

LAB = load_rig("lab")
MPA_HOLD = 300e3 / LAB.piston_area_m2 * 1e-6  # balances 300 kN


def test_sync_answers_feedback_pressures_truth_and_heartbeat(peers: Peers) -> None:
    peers.load(0, 300.0)
    out = peers.sync(0)
    assert out["_order"]["names"] == [
        "RigFeedback",
        "RigPressures",
        "RigTruth",
        "RigTruth",
        "RigTruth",
        "Heartbeat_Rig",
    ]
    fb = out["RigFeedback"]
    assert fb["Step"] == 0 and fb["RigState"] == "Running"
    assert fb["EncoderPosition"] == pytest.approx(200.0)
    assert fb["ThrustActive"] == 0  # no command yet: holding
    assert out["Heartbeat_Rig"]["NodeState"] == "Running"
    assert out["RigTruth.Motion"]["TruePosition"] == pytest.approx(200.0)
    peers.heartbeat(0)
    peers.thrust(0, 16.0)
    for k in range(1, 29):
        out = peers.step(k, 16.0)
    fb = out["RigFeedback"]
    assert fb["Step"] == 28 and fb["ThrustActive"] == 1
    assert fb["EncoderPosition"] > 200.1  # 16 MPa * 0.0254 m2 = 407 kN > 300 kN + friction
    assert fb["EncoderPosition"] / 0.005 == pytest.approx(round(fb["EncoderPosition"] / 0.005))
    assert out["RigPressures"]["ThrustPressure"] == pytest.approx(16.0, abs=0.002)
    assert out["RigPressures"]["LoadPressure"] == pytest.approx(
        300e3 / LAB.load_area_m2 * 1e-6, abs=0.002
    )
    assert out["RigTruth.Forces"]["LoadForce"] == pytest.approx(300.0, abs=0.01)
    assert out["RigTruth.Forces"]["ThrustForce"] == pytest.approx(
        16e6 * LAB.piston_area_m2 / 1e3, rel=1e-4
    )


def _run_healthy(peers: Peers, until: int, mpa: float = 16.0) -> None:
    peers.load(0, 300.0)
    for k in range(until + 1):
        peers.step(k, mpa)


def test_watchdog_trips_at_the_third_missed_period_counted_in_steps(peers: Peers) -> None:
    _run_healthy(peers, 5)  # commands for steps 0..5
    for k in (6, 7, 8):  # commands for 6, 7 missing: still running (holds the last command)
        out = peers.sync(k)
        peers.heartbeat(k)
        assert out["RigFeedback"]["RigState"] == "Running", k
        assert out["RigFeedback"]["ThrustActive"] == 1
    out = peers.sync(9)  # the command for step 8 is the third one missing
    assert out["RigFeedback"]["RigState"] == "SafeStop"
    assert out["RigFeedback"]["ThrustActive"] == 0
    assert out["Heartbeat_Rig"]["Reason"] == "CommandTimeout"


def test_safe_stop_holds_position_and_needs_re_enable(peers: Peers) -> None:
    _run_healthy(peers, 5)
    for k in (6, 7, 8):
        peers.sync(k)
        peers.heartbeat(k)
    out = peers.sync(9)
    assert out["RigFeedback"]["RigState"] == "SafeStop"
    x_stop = out["RigTruth.Motion"]["TruePosition"]
    peers.heartbeat(9)
    peers.thrust(9, 16.0)  # the controller is back but does not re-enable
    for k in range(10, 30):
        out = peers.sync(k)
        peers.heartbeat(k)
        peers.thrust(k, 16.0)
        assert out["RigFeedback"]["RigState"] == "SafeStop"
        assert out["RigPressures"]["ThrustPressure"] < 16.0 * 0.5 ** (k - 9) + 0.002  # to 0 Pa
    assert out["Heartbeat_Rig"]["Reason"] == "ReEnableRequired"
    # held against the 300 kN load at 0 Pa thrust: not pushed back (check valves closed)
    assert out["RigTruth.Motion"]["TruePosition"] >= x_stop - 1e-4
    assert out["RigTruth.Motion"]["TrueVelocity"] == pytest.approx(0.0, abs=1e-4)
    out = peers.sync(30)
    peers.heartbeat(30)
    peers.thrust(30, 0.0, enable=0)  # re-enable: 0 ...
    out = peers.sync(31)
    assert out["RigFeedback"]["RigState"] == "SafeStop"
    peers.heartbeat(31)
    peers.thrust(31, 16.0, enable=1)  # ... then 1
    out = peers.sync(32)
    assert out["RigFeedback"]["RigState"] == "Running"
    assert out["RigFeedback"]["ThrustActive"] == 1
    assert out["Heartbeat_Rig"]["Reason"] == "None"


def test_lost_controller_heartbeat_trips_while_commands_keep_coming(peers: Peers) -> None:
    _run_healthy(peers, 3)
    for k in (4, 5, 6):
        out = peers.sync(k)
        peers.thrust(k, 16.0)
        assert out["RigFeedback"]["RigState"] == "Running"
    out = peers.sync(7)
    assert out["RigFeedback"]["RigState"] == "SafeStop"
    assert out["Heartbeat_Rig"]["Reason"] == "ControllerHeartbeatLost"
    peers.thrust(7, 0.0, enable=0)
    peers.sync(8)
    peers.thrust(8, 16.0, enable=1)  # re-enable without a heartbeat is refused
    assert peers.sync(9)["RigFeedback"]["RigState"] == "SafeStop"


def test_bad_frames_are_dropped_counted_and_never_reach_the_plant(peers: Peers) -> None:
    _run_healthy(peers, 2, mpa=MPA_HOLD)
    db = peers.db
    out = peers.sync(3)
    peers.heartbeat(3)
    x3 = out["RigTruth.Motion"]["TruePosition"]
    good = codec.Transmitter(db).message(
        "ThrustCmd",
        {  # not from the controller's counter
            "ThrustEnable": 1,
            "Step": 3,
            "ThrustPressure": 30.0,
            "GroupMask": 1,
        },
    )
    corrupt = can.Message(
        arbitration_id=good.arbitration_id,
        is_extended_id=False,
        data=bytes([good.data[0] ^ 0xFF]) + bytes(good.data[1:]),
    )
    assert peers.node.on_frame(corrupt, peers.now(3)) == []  # CRC
    peers.thrust(2, 30.0)  # old step (2 < 3)
    peers.thrust(3, 30.0, mask=0b0010)  # a group the lab rig does not have
    # out of range: 45 MPa is outside the DBC range 0..40 (raw-encoded, with a valid CRC)
    data = bytearray(
        db.message("ThrustCmd").encode(
            {
                "E2E_CRC": 0,
                "E2E_Counter": 9,
                "ThrustEnable": 1,
                "Step": 3,
                "ThrustPressure": 45.0,
                "GroupMask": 1,
            },
            strict=False,
        )
    )
    data[0] = db._crc(data, db.info["ThrustCmd"].data_id_list)
    peers.node.on_frame(
        can.Message(arbitration_id=good.arbitration_id, data=bytes(data), is_extended_id=False),
        peers.now(3),
    )
    for k in (4, 5):
        out = peers.sync(k)
        peers.heartbeat(k)
    hb = out["Heartbeat_Rig"]
    assert hb["CrcErrors"] == 1
    assert hb["CounterErrors"] == 0
    assert hb["RejectedFrames"] == 3  # old step, bad group mask, out of range
    # the plant never saw 30 MPa: it still holds the balanced 300 kN command (no advance)
    assert out["RigTruth.Motion"]["TruePosition"] == pytest.approx(x3, abs=1e-3)
    assert out["RigPressures"]["ThrustPressure"] == pytest.approx(MPA_HOLD, abs=0.002)


def test_repeated_counter_is_dropped(peers: Peers) -> None:
    _run_healthy(peers, 2, mpa=MPA_HOLD)
    peers.sync(3)
    msg = peers.thrust_msg(3, MPA_HOLD)
    peers.node.on_frame(msg, peers.now(3))
    peers.node.on_frame(msg, peers.now(3))  # the same frame again: counter repeats
    out = peers.sync(4)
    assert out["Heartbeat_Rig"]["CounterErrors"] == 1


def _run(
    node: RigNode,
    commands: list[float],
    *,
    realtime_offset_s: float | None = None,
    latency_s: float = 0.0,
) -> float:
    peers = Peers(node, mode="Realtime" if realtime_offset_s is not None else "Lockstep")
    peers.load(0, 300.0)
    x = 0.0
    for k, mpa in enumerate(commands):
        out = peers.sync(k)
        x = out["RigTruth.Motion"]["TruePosition"]
        peers.heartbeat(k)
        peers.thrust(k, mpa, offset_s=realtime_offset_s or 0.0)
    return float(peers.sync(len(commands))["RigTruth.Motion"]["TruePosition"]) if commands else x


def _by_hand(segments: list[tuple[float, float]]) -> float:
    """Plant driven directly: (duration, MPa) segments, 300 kN load from t = 0; position in mm."""
    p = LAB
    s = plant.initial_state(p, 0.2)
    for dt, mpa in segments:
        s = plant.advance(
            p,
            s,
            thrust_pressure_setpoint_Pa=mpa * 1e6,
            load_force_N=300e3,
            group_mask=1,
            dt_s=dt,
            retract_lock_m=None if mpa else s.position_m,
        )
    return s.position_m * 1e3


def test_lockstep_latency_delays_each_command() -> None:
    cmds = [16.0, 17.0, 15.0]
    x = _run(RigNode(LAB, start_position_m=0.2, latency_s=0.03), cmds)
    # [0, 0.03) hold (no command yet), then 16, and each later command 30 ms into its period
    hand = _by_hand([(0.03, 0.0), (0.08, 16.0), (0.08, 17.0), (0.05, 15.0)])
    assert x == pytest.approx(hand, abs=1e-4)  # TruePosition resolution 0.1 um
    x0 = _run(RigNode(LAB, start_position_m=0.2), cmds)
    assert x0 == pytest.approx(_by_hand([(0.08, 16.0), (0.08, 17.0), (0.08, 15.0)]), abs=1e-4)
    assert abs(x - x0) > 1e-3


def test_realtime_commands_apply_from_their_arrival() -> None:
    cmds = [16.0, 17.0, 15.0]
    x = _run(RigNode(LAB, start_position_m=0.2), cmds, realtime_offset_s=0.02)
    hand = _by_hand([(0.02, 0.0), (0.08, 16.0), (0.08, 17.0), (0.06, 15.0)])
    assert x == pytest.approx(hand, abs=1e-4)


def test_load_command_of_step_k_applies_from_t_k() -> None:
    m = load_rig("machine")  # no load-valve lag: the truth shows the load of the last interval
    peers = Peers(RigNode(m))
    peers.load(0, 4000.0)
    out = peers.sync(0)
    peers.heartbeat(0)
    peers.load(1, 5000.0)  # the bench sends LoadCmd(k) just before BenchSync(k)
    out = peers.sync(1)
    assert out["RigTruth.Forces"]["LoadForce"] == pytest.approx(4000.0, abs=0.01)
    peers.heartbeat(1)
    peers.load(2, 5000.0)
    out = peers.sync(2)
    assert out["RigTruth.Forces"]["LoadForce"] == pytest.approx(5000.0, abs=0.01)


def test_stop_goes_to_ready_and_a_new_run_restarts_the_watchdog(peers: Peers) -> None:
    _run_healthy(peers, 3)
    out = peers.stop()
    assert out["Heartbeat_Rig"]["NodeState"] == "Ready"
    assert out["Heartbeat_Rig"]["Reason"] == "Stopped"
    assert peers.node.stopped
    out = peers.sync(0)
    assert out["RigFeedback"]["RigState"] == "Running"


def test_idle_heartbeat_once_per_period() -> None:
    node = RigNode(LAB)
    peers = Peers(node)
    first = peers.decode(node.on_idle(5.0))
    assert first["Heartbeat_Rig"]["NodeState"] == "Ready"
    assert first["Status_Rig"]["Answered"] == 0  # no step answered yet
    assert first["Status_Rig"]["EncoderPosition"] == pytest.approx(LAB.start_position_m * 1e3)
    assert node.on_idle(5.05) == []
    assert first["_order"]["names"] == ["Heartbeat_Rig", "Status_Rig"]
    assert len(node.on_idle(5.081)) == 2


def test_a_waiting_rig_repeats_the_last_step_it_answered(peers: Peers) -> None:
    _run_healthy(peers, 5)
    for now in (1.0e4, 1.0e4 + 0.1):  # however long it waits: the same proof, nothing else
        out = peers.decode(peers.node.on_idle(now))
        assert out["_order"]["names"] == ["Heartbeat_Rig", "Status_Rig"]
        assert out["Status_Rig"]["Step"] == 5 and out["Status_Rig"]["Answered"] == 1
    assert peers.node.k_last == 5


def test_a_machine_command_may_drive_any_group_subset() -> None:
    m = load_rig("machine")
    peers = Peers(RigNode(m))
    peers.load(0, 4000.0)
    peers.sync(0)
    peers.heartbeat(0)
    peers.thrust(0, 20.0, mask=0b1001)  # groups 1 and 4: 3 + 5 cylinders
    out = peers.sync(1)
    force = 20e6 * m.piston_area_m2 * 8 / 1e3
    assert out["RigTruth.Forces"]["ThrustForce"] == pytest.approx(force, rel=1e-5)


def test_no_can_id_or_byte_layout_in_the_emulator() -> None:
    root = Path(__file__).resolve().parents[2] / "rig_emulator"
    for path in root.rglob("*.py"):
        text = path.read_text()
        for banned in ("arbitration_id=", "struct.pack", "struct.unpack", "0x0", "0x1", "0x7"):
            assert banned not in text, f"{path.name} contains {banned!r}"


def test_lockstep_holds_a_sync_that_overtook_the_command_it_follows(peers: Peers) -> None:
    """On zenoh, BenchSync(k) may reach the rig before ThrustCmd(k-1): the rig waits for it."""
    _run_healthy(peers, 5)
    peers.sync(6)
    peers.heartbeat(6)
    sync7 = peers.bench.message(
        "BenchSync",
        {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 7, "Period": peers.period_ms},
    )
    assert peers.node.on_frame(sync7, peers.now(7)) == []  # held: ThrustCmd(6) is in flight
    out = peers.decode(peers.node.on_frame(peers.thrust_msg(6, 16.0), peers.now(7) + 0.001))
    assert out["RigFeedback"]["Step"] == 7  # released by the command, which reached the plant
    assert peers.node.cmd_step == 6 and peers.node.rejected_extra == 0


def test_a_held_sync_is_released_by_the_diagnostics_of_a_lost_command(peers: Peers) -> None:
    _run_healthy(peers, 5)
    peers.sync(6)
    peers.heartbeat(6)
    sync7 = peers.bench.message(
        "BenchSync",
        {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 7, "Period": peers.period_ms},
    )
    assert peers.node.on_frame(sync7, peers.now(7)) == []  # held for ThrustCmd(6)
    diag = peers.ctl.message(
        "ControllerDiag",
        {
            "DiagMux": "State",
            "DiagStep": 6,
            "VelocityEstimate": 0.0,
            "ThrustSaturation": "None",
            "AdaptationFrozen": 0,
        },
    )
    out = peers.decode(peers.node.on_frame(diag, peers.now(7) + 0.001))  # ThrustCmd(6) was lost
    assert out["RigFeedback"]["Step"] == 7 and peers.node.cmd_step == 5


def test_no_hold_when_the_diagnostics_already_told_the_command_was_lost(peers: Peers) -> None:
    _run_healthy(peers, 5)
    peers.sync(6)
    peers.heartbeat(6)
    diag = peers.ctl.message(
        "ControllerDiag",
        {
            "DiagMux": "State",
            "DiagStep": 6,
            "VelocityEstimate": 0.0,
            "ThrustSaturation": "None",
            "AdaptationFrozen": 0,
        },
    )
    assert peers.node.on_frame(diag, peers.now(6) + 0.01) == []  # ThrustCmd(6) never came
    sync7 = peers.bench.message(
        "BenchSync",
        {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 7, "Period": peers.period_ms},
    )
    out = peers.decode(peers.node.on_frame(sync7, peers.now(7)))
    assert out["RigFeedback"]["Step"] == 7  # answered at once, no hold


def test_a_held_sync_waits_for_ever_on_the_wall_clock_and_a_status_releases_it(
    peers: Peers,
) -> None:
    _run_healthy(peers, 5)
    peers.sync(6)
    peers.heartbeat(6)
    sync7 = peers.bench.message(
        "BenchSync",
        {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 7, "Period": peers.period_ms},
    )
    assert peers.node.on_frame(sync7, peers.now(7)) == []
    idle = peers.decode(peers.node.on_idle(peers.now(7) + 60.0))  # a minute later: still held
    assert "RigFeedback" not in idle and peers.node.k_last == 6
    status = peers.ctl.message(
        "Status_Controller", {"NodeState": "Running", "Step": 6, "Answered": 1}
    )
    out = peers.decode(peers.node.on_frame(status, peers.now(7) + 61.0))
    assert out["RigFeedback"]["Step"] == 7 and peers.node.cmd_step == 5


def test_run_without_command_advances_at_once(peers: Peers) -> None:
    _run_healthy(peers, 5)
    peers.sync(6)
    peers.heartbeat(6)
    out = peers.sync(7)  # the fake bench never got ThrustCmd(6): RunNoCommand
    assert out["RigFeedback"]["Step"] == 7 and peers.node.cmd_step == 5


def _every_5() -> Peers:
    return Peers(RigNode(LAB, start_position_m=0.2, diag_every=5))


def test_diag_every_5_sends_truth_and_heartbeat_only_on_multiples_of_5() -> None:
    peers = _every_5()
    peers.load(0, 300.0)
    truth_steps, hb_steps = [], []
    for k in range(31):
        out = peers.sync(k)
        names = out["_order"]["names"]
        assert names[:2] == ["RigFeedback", "RigPressures"]
        assert out["RigFeedback"]["RigState"] == "Running", k
        if "RigTruth" in names:
            assert names.count("RigTruth") == 3
            truth_steps.append(k)
        if "Heartbeat_Rig" in names:
            hb_steps.append(k)
        if k % 5 == 0:
            peers.heartbeat(k // 5)  # the controller's heartbeat comes every 5 steps too
        peers.thrust(k, 16.0)
    assert truth_steps == hb_steps == list(range(0, 31, 5))


def test_diag_every_5_heartbeat_watchdog_counts_three_intervals_of_5_steps() -> None:
    peers = _every_5()
    peers.load(0, 300.0)
    for k in range(31):  # healthy: heartbeats at 0, 5, ..., 30
        peers.sync(k)
        if k % 5 == 0:
            peers.heartbeat(k // 5)
        peers.thrust(k, 16.0)
    for k in range(31, 46):  # the heartbeats of 35, 40, 45 go missing; commands keep coming
        out = peers.sync(k)
        assert out["RigFeedback"]["RigState"] == "Running", k
        peers.thrust(k, 16.0)
    out = peers.sync(46)  # (46 - 1) - 30 = 15 = 3 intervals of 5 steps without a heartbeat
    assert out["RigFeedback"]["RigState"] == "SafeStop"
    assert out["Heartbeat_Rig"]["Reason"] == "ControllerHeartbeatLost"  # sent at once: new state


def test_diag_every_5_keeps_the_command_watchdog_at_3_steps() -> None:
    peers = _every_5()
    peers.load(0, 300.0)
    for k in range(6):
        peers.sync(k)
        if k % 5 == 0:
            peers.heartbeat(k // 5)
        peers.thrust(k, 16.0)
    for k in (6, 7, 8):
        assert peers.sync(k)["RigFeedback"]["RigState"] == "Running"
    out = peers.sync(9)  # the third command missing, as with --diag-every 1
    assert out["RigFeedback"]["RigState"] == "SafeStop"
    assert out["Heartbeat_Rig"]["Reason"] == "CommandTimeout"


def test_diag_every_5_changes_no_control_frame() -> None:
    feedback = {}
    for every in (1, 5):
        peers = Peers(RigNode(LAB, start_position_m=0.2, diag_every=every, seed=3))
        peers.load(0, 300.0)
        seen = []
        for k in range(40):
            out = peers.sync(k)
            seen.append((out["RigFeedback"], out["RigPressures"]))
            peers.heartbeat(k)
            peers.thrust(k, 16.0 if k < 20 else 11.0)
        feedback[every] = seen
    assert feedback[5] == feedback[1]


def test_the_cli_builds_the_node_with_its_diag_rate_and_refuses_a_bad_one() -> None:
    from protocol.errors import ConfigError
    from rig_emulator.cli import build

    node, bus = build(["--rig", "lab", "--bus", "virtual:abc", "--diag-every", "5"])
    assert node.diag_every == 5 and bus == "virtual:abc" and node.stopped is False
    with pytest.raises(ConfigError, match=r"--diag-every.*'0'.*\[1, 1000\]"):
        build(["--rig", "lab", "--bus", "virtual", "--diag-every", "0"])
