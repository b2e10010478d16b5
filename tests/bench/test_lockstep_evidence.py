"""Lockstep decided by evidence alone: the same scenario gives the same frames and the same figures
on the in-process bus (the synchronous switchboard: bench, rig and controller in one thread, frames
handed over by function call) and on zenoh (three OS processes), with the rig and then the
controller stopped (SIGSTOP) for 3 s each mid-run, and with the machine loaded by busy processes.
No assertion here is timed: the pauses and the load only change how long a run takes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import psutil
import pytest

from protocol import codec

DB = codec.load()
ENV = {**os.environ, "CI": "1"}
#: repeats change timing only: heartbeats and the lockstep status frames are left out
REPEATS = {DB.frame_id(n) for n in DB.names if n.startswith(("Heartbeat_", "Status_"))}
#: a busy loop bounded by itself (600 s), so that a killed test run cannot leave it spinning
BUSY = "import time\nend = time.monotonic() + 600\nwhile time.monotonic() < end: pass"
SCENARIO = "sim3"  # the position-triggered 5 MN load step: decided from a known step
CONTROLLER = "baseline"


def _streams(folder: Path) -> dict[str, list[bytes]]:
    """Per message (each has one sender), the payloads in the order they were logged."""
    out: dict[str, list[bytes]] = {}
    with can.LogReader(str(folder / "can.log")) as reader:
        for m in reader:
            if m.arbitration_id not in REPEATS:
                out.setdefault(DB.message_by_id(m.arbitration_id).name, []).append(bytes(m.data))
    return out


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def _bench(out: Path, bus: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench",
            "run",
            SCENARIO,
            "--controller",
            CONTROLLER,
            "--bus",
            bus,
            "--out",
            str(out),
            "--no-rrd",
            "--quiet",
        ],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        stdin=subprocess.DEVNULL,
    )


def _finish(bench: subprocess.Popen[str]) -> None:
    try:
        stdout, stderr = bench.communicate(timeout=400)
    finally:
        if bench.poll() is None:
            bench.kill()
    assert bench.returncode == 1, stdout + stderr  # baseline chatters on the machine: a fail


def _assert_same(run: Path, reference: Path) -> None:
    a, b = _streams(run), _streams(reference)
    assert set(a) == set(b)
    for name in sorted(a):
        assert a[name] == b[name], f"{name}: {len(a[name])} vs {len(b[name])} frames"
    ma, mb = _summary(run)["metrics"], _summary(reference)["metrics"]
    assert ma == mb
    assert _summary(run)["outcome"] == _summary(reference)["outcome"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The quiet run on the in-process bus: synchronous, no thread and no process for the nodes."""
    out = tmp_path_factory.mktemp("lockstep") / "virtual"
    _finish(_bench(out, "virtual"))
    s = _summary(out)
    assert s["node_runner"] == "switchboard"
    assert all(p["pid"] is None for p in s["processes"].values())
    assert s["frames"]["missed_steps"] == 0 and s["steps"] == 1001
    # the 5 MN step went out with the LoadCmd right after the first feedback at >= 40 mm
    loads = [DB.decode(DB.frame_id("LoadCmd"), p).signals for p in _streams(out)["LoadCmd"]]
    first = next(i for i, sig in enumerate(loads) if sig["LoadForce"] == 5000.0)
    feedback = [
        DB.decode(DB.frame_id("RigFeedback"), p).signals for p in _streams(out)["RigFeedback"]
    ]
    assert feedback[first - 1]["EncoderPosition"] >= 40.0 > feedback[first - 2]["EncoderPosition"]
    return out


def test_zenoh_three_processes_give_the_frames_and_figures_of_the_in_process_run(
    reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "zenoh"
    _finish(_bench(out, "zenoh"))
    assert _summary(out)["node_runner"] == "processes"
    _assert_same(out, reference)


def _node_pid(bench: subprocess.Popen[str], module: str, out: Path) -> int:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        for child in psutil.Process(bench.pid).children(recursive=True):
            try:
                with_module = module in child.cmdline()
            except psutil.Error:  # a short-lived child already gone (or a zombie not yet reaped)
                continue
            log = out / "can.log"
            if with_module and log.exists() and log.stat().st_size > 30_000:  # under way
                return child.pid
        assert bench.poll() is None, "the run ended before it could be paused"
        time.sleep(0.05)
    raise AssertionError(f"no {module} process")


def test_rig_and_controller_paused_3_s_each_change_nothing_but_the_duration(
    reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "paused"
    bench = _bench(out, "zenoh")
    try:
        for module in ("rig_emulator", "controller"):
            pid = _node_pid(bench, module, out)
            os.kill(pid, signal.SIGSTOP)
            time.sleep(3.0)  # the pause itself; nothing is asserted on time
            os.kill(pid, signal.SIGCONT)
            assert bench.poll() is None, "the pause did not fall inside the run"
    finally:
        _finish(bench)
    _assert_same(out, reference)


def test_a_loaded_machine_changes_nothing_but_the_duration(reference: Path, tmp_path: Path) -> None:
    busy = [
        subprocess.Popen([sys.executable, "-c", BUSY])  # killed by pid: no wrapper to orphan it
        for _ in range(2)
    ]
    try:
        runs = {bus: (tmp_path / bus, _bench(tmp_path / bus, bus)) for bus in ("virtual", "zenoh")}
        for _, bench in runs.values():
            _finish(bench)
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
    for bus in ("virtual", "zenoh"):
        _assert_same(tmp_path / bus, reference)
