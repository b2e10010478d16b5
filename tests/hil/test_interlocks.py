"""The safety interlocks, proven with real OS processes and real kills, timed in periods."""

from __future__ import annotations

import re
import signal
import subprocess
from pathlib import Path

import psutil
import pytest

from protocol import codec
from tests import support


@pytest.mark.slow
def test_controller_killed_rig_safe_stops_within_3_periods_at_safe_thrust(hil) -> None:
    run = hil.run(
        "exp1",
        controller="lugre-limited",
        bus=hil.processes_bus,
        faults={"bus": {"node": [{"node": "controller", "crash_after_frames": 2000}]}},
    )
    assert run.summary["processes"]["controller"]["exit_code"] == -signal.SIGKILL
    last_cmd = max(int(c["Step"]) for c in run.decoded("ThrustCmd"))
    assert run.safety["safe_stop"]
    assert run.safety["reason"] in ("CommandTimeout", "ControllerHeartbeatLost")
    assert run.safety["at_step"] - last_cmd - 1 <= 3  # periods without a command
    after = [p for p in run.decoded("RigPressures") if p["Step"] >= run.safety["at_step"] + 5]
    assert after and max(p["ThrustPressure"] for p in after) < 0.5  # thrust at its safe value
    # the DUT died: the run fails (exit 1) naming it, and every file it left is readable
    assert run.outcome == "fail" and run.result.exit_code == 1
    assert any("the controller process died" in f for f in run.reasons), run.reasons
    assert support.summary(run.folder)["outcome"] == "fail"
    support.rrd_verifies(run.folder)


@pytest.mark.slow
def test_rig_killed_controller_stops_commanding_within_3_periods_and_says_why(hil) -> None:
    run = hil.run(
        "exp1",
        controller="lugre-limited",
        bus=hil.processes_bus,
        faults={"bus": {"node": [{"node": "rig", "crash_after_frames": 3000}]}},
    )
    assert run.summary["processes"]["rig"]["exit_code"] == -signal.SIGKILL
    last_feedback = max(int(f["Step"]) for f in run.decoded("RigFeedback"))
    # the controller's heartbeats after the rig died: Fault, FeedbackStale, no more commands
    beats = run.decoded("Heartbeat_Controller")
    assert beats[-1]["NodeState"] == "Fault" and beats[-1]["Reason"] == "FeedbackStale"
    commands = [int(c["Step"]) for c in run.decoded("ThrustCmd")]
    assert max(commands) == last_feedback  # it answered the last feedback, nothing after
    # the controller's own account: "no RigFeedback since step j at BenchSync(k)" (after the
    # rig died the bench runs the last steps without waiting, so the log's order of the bench's
    # syncs and the controller's heartbeats says nothing about when it decided)
    said = re.search(
        r"no RigFeedback since step (\d+) at BenchSync\((\d+)\)",
        (run.folder / "controller.log").read_text(),
    )
    assert said is not None and int(said.group(1)) == last_feedback
    fault_at = int(said.group(2))
    assert fault_at is not None and fault_at - last_feedback - 1 <= 3
    # the emulated rig is the bench's, not the DUT's: its death makes the run invalid
    assert run.outcome == "error" and any("rig process died" in f for f in run.reasons)


@pytest.mark.slow
def test_bench_killed_leaves_no_orphans_and_readable_files(tmp_path: Path) -> None:
    out = tmp_path / "run"
    bench, children = support.realtime_run_under_way(out, output=False)
    try:
        bench.send_signal(signal.SIGKILL)
        bench.wait(10)
        _, alive = psutil.wait_procs(children, timeout=10)
        assert alive == [], f"orphans left: {[p.pid for p in alive]}"
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait()
    assert support.log_reads(out) > 100  # every frame decodes
    assert support.summary(out)["outcome"] == "running"  # the bench never judged: it says so
    assert (out / "scenario.toml").read_text().startswith('name = "exp1"')
    printed = subprocess.run(
        ["rerun", "rrd", "print", str(out / "run.rrd")],
        capture_output=True,
        text=True,
        env=support.env(),
        timeout=120,
    )
    assert printed.returncode == 0, printed.stderr  # readable, though it has no footer


@pytest.mark.hardware
def test_an_armed_session_reaches_the_real_interface(hil_bus: str) -> None:
    """Runs only with --hil-bus <interface>:<channel> --hil-arm. Unarmed, a send is refused;
    armed, the frame goes out and the interface itself hands it back (receive_own_messages)."""
    from protocol.bus import open_bus
    from protocol.errors import NotArmedError

    msg = codec.Transmitter().message(
        "Heartbeat_Bench",
        {
            "NodeState": "Ready",
            "AliveCounter": 0,
            "Reason": "None",
            "CrcErrors": 0,
            "CounterErrors": 0,
            "RejectedFrames": 0,
        },
    )
    with open_bus(hil_bus, arm=False, role="bench") as bus, pytest.raises(NotArmedError):
        bus.send(msg)
    with open_bus(hil_bus, arm=True, role="bench", receive_own_messages=True) as bus:
        bus.send(msg)
        echo = bus.recv(timeout=2.0)  # liveness guard only
        while echo is not None and echo.arbitration_id != msg.arbitration_id:
            echo = bus.recv(timeout=2.0)
    assert echo is not None, f"{hil_bus} did not hand the sent frame back"
    assert bytes(echo.data) == bytes(msg.data)


def test_a_real_interface_without_arming_sends_nothing_and_says_how(
    forks: support.CommandForks, tmp_path: Path
) -> None:
    proc = forks.bench(
        "run",
        "exp1",
        "--bus",
        "socketcan:can9",
        "--rig",
        "external",
        "--controller",
        "external",
        "--out",
        str(tmp_path / "r"),
    )
    assert proc.returncode == 2
    assert "--arm" in proc.stderr and "socketcan:can9" in proc.stderr
    assert not (tmp_path / "r").exists()  # refused before anything was opened or written
