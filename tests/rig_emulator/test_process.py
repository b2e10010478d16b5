"""The emulator through its entry points: main() in a thread on the virtual bus, and an OS
process on the zenoh bus answering BenchSync from this process. No sleeps: every wait is a
bounded ``bus.recv`` (safety net only, no timed assertion)."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import uuid
from typing import Any

import can
import pytest

from protocol import codec
from protocol.bus import open_bus
from rig_emulator.cli import main

SAFETY_S = 30.0


def _expect(bus: can.BusABC, rx: codec.Receiver, name: str, pred: Any = None) -> dict[str, Any]:
    import time

    deadline = time.monotonic() + SAFETY_S
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.5)
        if msg is None:
            continue
        d = rx.accept(msg)
        if d is not None and d.name == name and (pred is None or pred(d.signals)):
            return d.signals
    pytest.fail(f"no {name} within {SAFETY_S} s (safety net)")


def _drive(bus: can.BusABC) -> None:
    db = codec.load()
    bench, ctl = codec.Transmitter(db), codec.Transmitter(db)
    rx = codec.Receiver(db, names={"RigFeedback", "Heartbeat_Rig"})
    _expect(bus, rx, "Heartbeat_Rig")  # the rig is up
    bus.send(bench.message("LoadCmd", {"LoadEnable": 1, "Step": 0, "LoadForce": 300.0}))
    positions = []
    for k in range(4):
        bus.send(
            bench.message(
                "BenchSync",
                {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": k, "Period": 80.0},
            )
        )
        fb = _expect(bus, rx, "RigFeedback", lambda s, k=k: s["Step"] == k)
        assert fb["RigState"] == "Running"
        positions.append(fb["EncoderPosition"])
        bus.send(
            ctl.message(
                "Heartbeat_Controller",
                {
                    "NodeState": "Running",
                    "AliveCounter": k,
                    "Reason": "None",
                    "CrcErrors": 0,
                    "CounterErrors": 0,
                    "RejectedFrames": 0,
                },
            )
        )
        bus.send(
            ctl.message(
                "ThrustCmd", {"ThrustEnable": 1, "Step": k, "ThrustPressure": 18.0, "GroupMask": 1}
            )
        )
    assert positions[0] == pytest.approx(210.0)
    assert positions[-1] > positions[0]  # 18 MPa = 458 kN > 300 kN + friction: it advances
    bus.send(
        bench.message(
            "BenchSync", {"RunMode": "Lockstep", "SyncCommand": "Stop", "Step": 4, "Period": 80.0}
        )
    )
    hb = _expect(bus, rx, "Heartbeat_Rig", lambda s: s["Reason"] == "Stopped")
    assert hb["NodeState"] == "Ready"


def test_main_in_a_thread_on_the_virtual_bus_exits_on_stop() -> None:
    channel = f"rigtest-{uuid.uuid4().hex[:8]}"
    result: list[int] = []
    thread = threading.Thread(
        target=lambda: result.append(
            main(
                [
                    "--rig",
                    "lab",
                    "--bus",
                    f"virtual:{channel}",
                    "--start-position-mm",
                    "210",
                    "--exit-on-stop",
                ]
            )
        ),
        daemon=True,
    )
    bus = open_bus(f"virtual:{channel}", role="test")
    try:
        thread.start()
        _drive(bus)
        thread.join(SAFETY_S)
    finally:
        bus.shutdown()
    assert result == [0]


def test_main_with_a_stop_event_and_bad_options() -> None:
    assert main(["--rig", "nowhere", "--bus", "virtual"]) == 2
    assert main(["--rig", "lab", "--bus", "udp_multicast"]) == 2
    assert main(["--rig", "lab"]) == 2  # argparse: --bus missing
    stop = threading.Event()
    out: list[int] = []
    t = threading.Thread(
        target=lambda: out.append(
            main(["--rig", "machine", "--bus", f"virtual:{uuid.uuid4().hex[:8]}"], stop_event=stop)
        )
    )
    t.start()
    stop.set()
    t.join(SAFETY_S)
    assert out == [0]


def test_help_documents_every_option() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "rig_emulator", "--help"],
        capture_output=True,
        text=True,
        timeout=SAFETY_S,
    )
    assert done.returncode == 0
    for option in (
        "--rig",
        "--bus",
        "--start-position-mm",
        "--latency-s",
        "--seed",
        "--faults",
        "--exit-on-stop",
        "--arm",
    ):
        assert option in done.stdout


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_os_process_on_zenoh_answers_bench_sync() -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    spec = f"zenoh:rig{uuid.uuid4().hex[:8]}?connect={endpoint}"
    import os

    env = {**os.environ, "CI": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig_emulator",
            "--rig",
            "lab",
            "--bus",
            spec,
            "--start-position-mm",
            "210",
            "--exit-on-stop",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        bus = open_bus(spec, role="test")
        try:
            _drive(bus)
        finally:
            bus.shutdown()
        _out, err = proc.communicate(timeout=SAFETY_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "exit (BenchSync Stop received" in err


def test_sigterm_stops_the_process_cleanly() -> None:
    import os
    import signal

    channel = f"zenoh:rig{uuid.uuid4().hex[:8]}?connect=tcp/127.0.0.1:{_free_port()}"
    env = {**os.environ, "CI": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig_emulator", "--rig", "lab", "--bus", channel],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        bus = open_bus(channel, role="test")
        try:
            rx = codec.Receiver(codec.load(), names={"Heartbeat_Rig"})
            _expect(bus, rx, "Heartbeat_Rig")  # up and running its loop
        finally:
            bus.shutdown()
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=SAFETY_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "exit (signal SIGTERM)" in err
