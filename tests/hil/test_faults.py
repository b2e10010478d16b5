"""Seeded faults on the bus and on the rig: what the controllers hold, what the interlocks catch."""

from __future__ import annotations

import pytest

from protocol import codec

SITE_TOLERANCE_MM = 2.0


def _holds_site_tolerance(run) -> None:
    m = run.metrics
    assert not run.safety["safe_stop"], run.failures
    assert m["site_tolerance_time_s"] is not None, m
    assert m["site_tolerance_time_s"] <= 20.0, m  # inside 2 mm for good after the start-up


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("message", ["ThrustCmd", "RigFeedback"])
def test_lugre_tuned_holds_the_site_tolerance_with_5_percent_frame_loss(
    hil, message: str, seed: int
) -> None:
    """5 % of the loop's commands (or of its feedback) lost at random. Three losses in a row
    (p = 1.25e-4 a step, ~9 % a minute) trip the 3-period watchdog by design; these seeds do not
    draw one, and the test below shows the trip."""
    loss = {"bus": {"rule": [{"message": message, "drop_rate": 0.05}]}}
    run = hil.run("exp1", controller="lugre-tuned", faults=loss, seed=seed, record_rrd=False)
    _holds_site_tolerance(run)
    arrived = run.summary["frames"]["by_message"][message]
    assert 751 - 70 < arrived < 751 - 15  # about 5 % really were lost
    assert (run.folder / "faults.toml").read_text().count("drop_rate = 0.05") == 1


@pytest.mark.parametrize("seed", [0, 1])
def test_loss_of_every_frame_is_held_or_tripped_with_a_reason(hil, seed: int) -> None:
    """5 % loss of *every* frame (syncs, feedback, commands, heartbeats): per step the loop loses
    ~14 % of its commands, so three in a row (~0.3 % a step) happen in most minutes. Either the
    controller holds the site tolerance or the 3-period interlocks trip and say why, never worse."""
    run = hil.run(
        "exp1",
        controller="lugre-tuned",
        record_rrd=False,
        seed=seed,
        faults={"bus": {"rule": [{"message": "*", "drop_rate": 0.05}]}},
    )
    if not run.safety["safe_stop"]:
        _holds_site_tolerance(run)
        return
    # tripped: the run fails, and says which interlock and why
    assert run.verdict == "fail" and "the rig entered safe-stop" in run.failures
    assert run.safety["reason"] in ("CommandTimeout", "ControllerHeartbeatLost")
    assert run.summary["ended_early"].startswith("the rig is in safe-stop")


def test_lugre_tuned_holds_the_site_tolerance_through_a_25_percent_earth_pressure_step(hil) -> None:
    step = {"rig": {"load": [{"kind": "step", "force_kN": 75.0, "from_mm": 225.0}]}}
    run = hil.run("exp1", controller="lugre-tuned", faults=step, record_rrd=False)
    _holds_site_tolerance(run)
    loads = [t["LoadForce"] for t in run.decoded("RigTruth") if "LoadForce" in t]
    assert max(loads) == pytest.approx(375.0, abs=1.0)  # 300 kN + 25 %


@pytest.mark.xdist_group("paper_runs")
def test_lugre_on_the_machine_earth_pressure_step_stays_inside_the_site_tolerance(
    paper_runs,
) -> None:
    run = paper_runs.get("sim3", "lugre")  # 4 -> 5 MN at 40 mm; the paper suite's run
    _holds_site_tolerance(run)


def test_corrupted_commands_never_move_the_plant(hil) -> None:
    run = hil.run(
        "exp1",
        controller="lugre",
        record_rrd=False,
        expect={"safe_stop": True},
        faults={"bus": {"rule": [{"message": "ThrustCmd", "corrupt_rate": 1.0}]}},
    )
    truth = [t["TruePosition"] for t in run.decoded("RigTruth") if "TruePosition" in t]
    assert max(truth) - min(truth) < 0.02  # pre-sliding at most: nothing drove the cylinders
    thrust = codec.load().frame_id("ThrustCmd")  # counted, not decoded: their CRC is wrong
    sent = sum(1 for m in run.frames() if m.arbitration_id == thrust)
    hb = run.decoded("Heartbeat_Rig")
    assert sent >= 10 and hb[-1]["CrcErrors"] >= sent - 2  # every command caught by the E2E CRC
    assert run.safety["safe_stop"] and run.safety["at_step"] <= 3
    assert run.verdict == "pass"  # the scenario expected the safe-stop


@pytest.mark.xdist_group("paper_runs")
def test_replayed_commands_are_dropped_and_change_nothing(hil, paper_runs) -> None:
    clean = paper_runs.get("exp2", "lugre-tuned")  # the paper suite's run
    replay = hil.run(
        "exp2",
        controller="lugre-tuned",
        record_rrd=False,
        faults={"bus": {"rule": [{"message": "ThrustCmd", "duplicate_rate": 1.0}]}},
    )
    hb = replay.decoded("Heartbeat_Rig")
    assert hb[-1]["CounterErrors"] >= 750  # every replayed copy dropped for its repeated counter
    a = [f["EncoderPosition"] for f in clean.decoded("RigFeedback")]
    b = [f["EncoderPosition"] for f in replay.decoded("RigFeedback")]
    assert a == b  # the plant saw exactly the same commands


def test_a_babbling_node_is_counted_and_does_not_move_the_plant(hil) -> None:
    """The controller's own bus babbles: garbage ThrustCmd from the controller's session, on its
    key, under its id, so it passes every sender check of every bus and reaches the rig's E2E
    receiver, which counts it and lets none of it move the plant. (Garbage under an id the
    babbling node does not own never gets that far on a zenoh mesh: every receiver's sender
    binding drops it as foreign, see docs/zenoh-bus.md.)"""
    babble = {
        "bus": {
            "node": [
                {
                    "node": "controller",
                    "babble_message": "ThrustCmd",
                    "babble_rate_hz": 500.0,
                    "babble_after_frames": 40,
                }
            ]
        }
    }
    run = hil.run("exp1", controller="lugre-tuned", faults=babble, record_rrd=False)
    thrust = codec.load().frame_id("ThrustCmd")
    rx = codec.Receiver(names=["ThrustCmd"])  # the bench's can.log, checked as the rig does
    commands = [m for m in run.frames() if m.arbitration_id == thrust]
    babbled = len(commands) - sum(rx.accept(m) is not None for m in commands)
    hb = run.decoded("Heartbeat_Rig")[-1]
    caught = hb["CrcErrors"] + hb["CounterErrors"] + hb["RejectedFrames"]
    print(f"{babbled} ThrustCmd babbled, {caught} counted by the rig ({hb})")
    assert 100 < caught <= babbled, (hb, babbled)  # the rig counted the babble it received
    assert run.verdict == "pass", run.failures  # garbage never reached the plant
    assert run.summary["security"]["foreign_frames"] == {}  # the controller's own key and id


def test_a_silent_controller_sends_the_rig_to_safe_stop_within_3_periods(hil) -> None:
    run = hil.run(
        "exp1",
        controller="lugre",
        record_rrd=False,
        expect={"safe_stop": True},
        faults={"bus": {"node": [{"node": "controller", "silent_after_frames": 900}]}},
    )
    cmds = [int(c["Step"]) for c in run.decoded("ThrustCmd")]
    assert run.safety["safe_stop"]
    missed_periods = run.safety["at_step"] - max(cmds) - 1
    assert missed_periods == 3  # tripped at the third missed period, counted in steps
    pressures = run.decoded("RigPressures")
    assert pressures[-1]["ThrustPressure"] < 0.5  # thrust at its safe value (0 MPa, held)


@pytest.mark.parametrize(
    "rig_faults",
    [
        {"gauge": [{"gauge": "thrust", "bias_MPa": 1.0, "drift_MPa_per_s": 0.01}]},
        {
            "friction": [
                {"from_mm": 215.0, "until_mm": 230.0, "coulomb_scale": 1.5, "stiction_scale": 1.5}
            ]
        },
        {"valve": [{"valve": "thrust", "kind": "lag", "time_constant_s": 0.2}]},
    ],
    ids=["gauge-bias-drift", "geology-friction-zone", "slow-valve"],
)
def test_rig_faults_the_controller_holds(hil, rig_faults: dict) -> None:
    run = hil.run("exp1", controller="lugre-tuned", faults={"rig": rig_faults}, record_rrd=False)
    _holds_site_tolerance(run)
