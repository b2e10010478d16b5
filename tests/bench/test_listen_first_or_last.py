"""A python-can tool on a run's channel, opened before the run or after it started: it hears the
run, stays open for the next run and hears that too; only another run's mesh refuses a run."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import can
import pytest

from protocol.bus import make_run_mesh
from protocol.errors import ConfigError
from protocol.interfaces.zenoh import mesh as mesh_mod

pytestmark = pytest.mark.slow

BENCH_SYNC = 0x10
THRUST_CMD = 0x20
RIG_FEEDBACK = 0x30


class Listener:
    """A real ``can.Bus(interface="zenoh")`` counting what it hears, per frame id."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="zenoh", channel=channel)
        self.heard: Counter[int] = Counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is not None:
                self.heard[msg.arbitration_id] += 1

    def take(self) -> Counter[int]:
        heard, self.heard = self.heard, Counter()
        return heard

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()


def _start_run(channel: str, out: Path) -> subprocess.Popen[str]:
    argv = ["run", "exp1", "--bus", f"zenoh:{channel}", "--out", str(out), "--no-rrd"]
    return subprocess.Popen(
        [sys.executable, "-m", "bench", *argv, "--no-report", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "CI": "1"},
    )


def _wait_for_run_mesh(channel: str, run: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 60  # liveness guard only
    while time.monotonic() < deadline and run.poll() is None:
        found = mesh_mod.load(channel)
        if found is not None and found.of_run:
            return
        time.sleep(0.02)
    pytest.fail(f"the run made no mesh on {channel!r} (exit {run.poll()})")


def _finish(run: subprocess.Popen[str]) -> str:
    out, _ = run.communicate(timeout=300)
    assert run.returncode == 0, out[-1500:]
    return out


def test_a_tool_opened_first_or_last_hears_the_run_and_the_next(tmp_path: Path) -> None:
    channel = f"listen{os.getpid()}"
    first = Listener(channel)  # before any run: the channel has no mesh yet
    assert first.bus.mode == "router"  # it holds an ad-hoc mesh for other tools meanwhile
    last: Listener | None = None
    try:
        run = _start_run(channel, tmp_path / "one")
        _wait_for_run_mesh(channel, run)  # the tool's ad-hoc mesh did not refuse the run
        last = Listener(channel)  # after the run started: joins its mesh at once
        assert last.bus.mode == "client" and last.bus.user == "tool"
        _finish(run)
        heard_first, heard_last = first.take(), last.take()
        for heard in (heard_first, heard_last):
            assert heard[BENCH_SYNC] > 10 and heard[THRUST_CMD] > 10 and heard[RIG_FEEDBACK] > 10
        # both tools stay open; the next run takes the channel again and both hear it
        _finish(_start_run(channel, tmp_path / "two"))
        for heard in (first.take(), last.take()):
            assert heard[BENCH_SYNC] > 10 and heard[THRUST_CMD] > 10, heard
    finally:
        first.close()
        if last is not None:
            last.close()
    assert mesh_mod.load(channel) is None  # nothing left behind


def test_only_a_run_refuses_a_run() -> None:
    channel = f"refuse{os.getpid()}"
    tool = can.Bus(interface="zenoh", channel=channel)
    try:
        run = make_run_mesh(f"zenoh:{channel}", roster=("bench",), started=())
        assert run is not None  # the tool's ad-hoc mesh gives way
        try:
            with pytest.raises(ConfigError, match="already in use by a run"):
                make_run_mesh(f"zenoh:{channel}", roster=("bench",), started=())
        finally:
            run.close()
    finally:
        tool.shutdown()
