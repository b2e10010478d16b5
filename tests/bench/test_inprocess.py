"""Lockstep on the in-process bus runs the bench, the rig and the controller in one thread, through
the switchboard: deterministic to the byte, the bus-fault table applied at each node's edge, a node
that raises is that node's death, every frame on a python-can bus of the run's channel, no thread
for the nodes, a valid rerun recording. Nothing here is timed."""

from __future__ import annotations

import subprocess
import threading
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest

from bench.run.runner import RunOptions, RunResult, run_scenario
from bench.scenario.load import parse_scenario
from controller.node import ControllerNode
from protocol import codec
from rig_emulator.node import RigNode

DB = codec.load()
SHORT = parse_scenario(
    """\
name = "inprocess"
duration_s = 4.0
[rig]
name = "lab"
[start]
position_mm = 199.5
[trajectory]
start_mm = 200.0
[[trajectory.speed]]
at_s = 0.0
mm_per_s = 1.0
[[load]]
at_s = 0.0
force_kN = 300.0
[expect]
settle_time_s_max = 4.0
final_error_mm_max = 5.0
settle_dwell_s = 1.0
""",
    "inprocess.toml",
)
STEPS = SHORT.steps + 1  # 51


def _run(tmp: Path, name: str, scenario: Any = SHORT, **options: Any) -> RunResult:
    options.setdefault("record_rrd", False)
    options.setdefault("controller", "lugre-tuned")
    return run_scenario(scenario, RunOptions(out=tmp / name, **options))


def _frames(folder: Path) -> list[tuple[int, bytes]]:
    with can.LogReader(str(folder / "can.log")) as reader:
        return [(m.arbitration_id, bytes(m.data)) for m in reader]


def _streams(folder: Path) -> dict[int, list[bytes]]:
    """Per message (one sender each), its payloads; heartbeats and status repeats (timing only)
    left out."""
    out: dict[int, list[bytes]] = {}
    for fid, data in _frames(folder):
        if not DB.message_by_id(fid).name.startswith(("Heartbeat_", "Status_")):
            out.setdefault(fid, []).append(data)
    return out


def _decoded(folder: Path, name: str) -> list[dict[str, Any]]:
    fid = DB.frame_id(name)
    return [DB.decode(i, d).signals for i, d in _frames(folder) if i == fid]


def _count(folder: Path, name: str) -> int:
    fid = DB.frame_id(name)
    return sum(1 for i, _ in _frames(folder) if i == fid)


def test_two_runs_write_the_same_can_log_to_the_byte(tmp_path: Path) -> None:
    loss = {"bus": {"rule": [{"message": "*", "drop_rate": 0.05}]}}
    a = _run(tmp_path, "a", replace(SHORT, faults=loss), seed=3)
    b = _run(tmp_path, "b", replace(SHORT, faults=loss), seed=3)
    assert a.summary["steps"] == b.summary["steps"] == STEPS
    log_a = (a.folder / "can.log").read_bytes()
    assert log_a == (b.folder / "can.log").read_bytes()
    assert a.summary["metrics"] == b.summary["metrics"]
    other = _run(tmp_path, "c", replace(SHORT, faults=loss), seed=4)
    assert (other.folder / "can.log").read_bytes() != log_a  # the seed decides what is lost


def test_the_bus_fault_table_applies_at_each_nodes_edge(tmp_path: Path) -> None:
    clean = _run(tmp_path, "clean")
    lossy = _run(
        tmp_path,
        "lossy",
        replace(SHORT, faults={"bus": {"rule": [{"message": "ThrustCmd", "drop_rate": 0.1}]}}),
        seed=1,
    )
    assert _count(clean.folder, "ThrustCmd") == STEPS
    steps = lossy.summary["steps"]
    lost = steps - _count(lossy.folder, "ThrustCmd")
    assert 1 <= lost <= steps // 4  # about 10 % of the commands never reached the bus ...
    assert lossy.outcome != "error", lossy.summary["reasons"]  # ... and each step still ended
    assert lossy.summary["frames"]["missed_steps"] == lost
    corrupt = _run(
        tmp_path,
        "corrupt",
        replace(SHORT, faults={"bus": {"rule": [{"message": "RigFeedback", "corrupt_rate": 1.0}]}}),
    )
    hb, ctl = (
        _decoded(corrupt.folder, "Heartbeat_Rig"),
        _decoded(corrupt.folder, "Heartbeat_Controller"),
    )
    assert ctl[-1]["CrcErrors"] >= STEPS - 5  # every feedback caught by the controller's E2E
    assert hb[-1]["CrcErrors"] == 0  # the rig's receiver saw clean frames: the fault is the rig's
    assert _count(corrupt.folder, "ThrustCmd") < 10  # no feedback accepted, nothing to answer


def _raising(original: Any, at_step: int, who: str) -> Any:
    def on_frame(self: Any, msg: can.Message, now_s: float) -> list[can.Message]:
        if msg.arbitration_id == DB.frame_id("BenchSync"):
            sig = DB.decode(msg.arbitration_id, msg.data).signals
            if sig["SyncCommand"] != "Stop" and int(sig["Step"]) == at_step:
                raise RuntimeError(f"{who} breaks at step {at_step}")
        result: list[can.Message] = original(self, msg, now_s)
        return result

    return on_frame


def test_a_controller_that_raises_fails_the_run_and_a_rig_that_raises_is_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with monkeypatch.context() as m:
        m.setattr(ControllerNode, "on_frame", _raising(ControllerNode.on_frame, 20, "law"))
        ctl = _run(tmp_path, "ctl")
    assert ctl.outcome == "fail", ctl.summary["reasons"]
    assert any(
        "the controller" in r and "at step 20" in r and "law breaks" in r
        for r in ctl.summary["reasons"]
    )
    assert ctl.summary["processes"]["controller"]["died_at_step"] == 20
    assert ctl.summary["processes"]["controller"]["exit_code"] == 1
    with monkeypatch.context() as m:
        m.setattr(RigNode, "on_frame", _raising(RigNode.on_frame, 30, "plant"))
        rig = _run(tmp_path, "rig")
    assert rig.outcome == "error", rig.summary["reasons"]
    assert any("the rig" in r and "at step 30" in r for r in rig.summary["reasons"])
    assert rig.summary["processes"]["rig"]["exit_code"] == 1


class _Mute:
    """From BenchSync(``at_step``) on, the node ignores every sync and its frames (and, with
    ``idle``, its idle repeats) go nowhere."""

    def __init__(self, cls: type, at_step: int, *, idle: bool) -> None:
        self.muted = False
        self.at_step = at_step
        self.on_frame = cls.on_frame
        self.idle_name = "on_idle" if hasattr(cls, "on_idle") else "poll"
        self.on_idle = getattr(cls, self.idle_name)
        self.idle = idle

    def install(self, m: pytest.MonkeyPatch, cls: type) -> None:
        mute = self

        def on_frame(node: Any, msg: can.Message, now_s: float) -> list[can.Message]:
            if msg.arbitration_id == DB.frame_id("BenchSync"):
                sig = DB.decode(msg.arbitration_id, msg.data).signals
                mute.muted |= sig["SyncCommand"] != "Stop" and int(sig["Step"]) >= mute.at_step
                if mute.muted:
                    return []  # the sync never reached it
            out: list[can.Message] = mute.on_frame(node, msg, now_s)
            return [] if mute.muted else out

        def on_idle(node: Any, now_s: float) -> list[can.Message]:
            out: list[can.Message] = mute.on_idle(node, now_s)
            return [] if mute.muted and mute.idle else out

        m.setattr(cls, "on_frame", on_frame)
        m.setattr(cls, self.idle_name, on_idle)


def test_a_step_that_cannot_end_is_an_error_naming_who_is_waiting(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The rig swallows the syncs from step 10 on but keeps its idle repeats: both nodes talk,
    neither finishes step 10; the idle rounds are bounded by --peer-timeout-s (simulated)."""
    with monkeypatch.context() as m:
        _Mute(RigNode, 10, idle=False).install(m, RigNode)
        result = _run(tmp_path, "stuck", peer_timeout_s=2.0)
    assert result.outcome == "error", result.summary["reasons"]
    reason = result.summary["reasons"][0]
    assert reason.startswith("no answer to step 10 within 2 s of simulated waiting"), reason
    assert "from: rig (last frame" in reason
    assert result.summary["steps"] == 10  # steps 0 to 9 ran


def test_a_controller_silent_for_the_peer_timeout_fails_the_run_naming_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with monkeypatch.context() as m:
        _Mute(ControllerNode, 10, idle=True).install(m, ControllerNode)
        result = _run(tmp_path, "silent", peer_timeout_s=2.0)
    assert result.outcome == "fail", result.summary["reasons"]
    assert any(
        r.startswith("the controller stopped answering at step 10")
        for r in result.summary["reasons"]
    ), result.summary["reasons"]
    assert result.summary["safety"]["safe_stop"]  # the rig's interlock caught the lost controller


def test_a_python_can_notifier_on_the_runs_channel_sees_every_frame(tmp_path: Path) -> None:
    channel = f"tap_{uuid.uuid4().hex[:8]}"
    listener = can.Bus(interface="virtual", channel=channel)
    reader = can.BufferedReader()
    notifier = can.Notifier(listener, [reader])
    try:
        result = _run(tmp_path, "tap", bus=f"virtual:{channel}")
    finally:
        notifier.stop()
        listener.shutdown()
    seen = []
    while (msg := reader.get_message(0)) is not None:
        seen.append((msg.arbitration_id, bytes(msg.data)))
    logged = _frames(result.folder)
    assert result.outcome == "pass", result.summary["reasons"]
    assert len(logged) > 10 * STEPS and seen == logged


def test_another_bench_on_the_channel_makes_the_run_an_error(tmp_path: Path) -> None:
    """Another bench of this process beats on the run's channel: the run hears it and stops."""
    channel = f"other_{uuid.uuid4().hex[:8]}"
    other = can.Bus(interface="virtual", channel=channel)
    tx = codec.Transmitter(DB)
    done = threading.Event()

    def beat() -> None:
        while not done.wait(0.005):
            signals = {"NodeState": "Running", "AliveCounter": 0, "Reason": "None"}
            counts = {"CrcErrors": 0, "CounterErrors": 0, "RejectedFrames": 0}
            other.send(tx.message("Heartbeat_Bench", {**signals, **counts}))

    beating = threading.Thread(target=beat)
    beating.start()
    try:
        result = _run(
            tmp_path, "refused", replace(SHORT, duration_s=60.0), bus=f"virtual:{channel}"
        )
    finally:
        done.set()
        beating.join()
        other.shutdown()
    assert result.outcome == "error"
    assert "another bench" in result.summary["reasons"][0], result.summary["reasons"]
    assert result.summary["steps"] < 751


def _started_threads(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    names: list[str] = []
    original = threading.Thread.start

    def start(self: threading.Thread) -> None:
        names.append(self.name)
        original(self)

    monkeypatch.setattr(threading.Thread, "start", start)
    return names


def test_no_thread_is_started_for_the_nodes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = set(threading.enumerate())
    started = _started_threads(monkeypatch)
    sync = _run(tmp_path, "sync")
    assert sync.outcome == "pass", sync.summary["reasons"]
    assert started == [] and set(threading.enumerate()) == before
    threaded = _run(tmp_path, "threads", node_threads=True)  # the probe sees threads when there are
    assert {"rig", "controller"} <= set(started)
    assert _streams(threaded.folder) == _streams(sync.folder)  # the same frames of each sender


def test_the_rerun_recording_of_an_in_process_run_verifies(tmp_path: Path) -> None:
    result = _run(tmp_path, "rrd", record_rrd=True)
    assert result.outcome == "pass", result.summary["reasons"]
    verify = subprocess.run(
        ["rerun", "rrd", "verify", str(result.folder / "run.rrd")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert verify.returncode == 0, verify.stderr
