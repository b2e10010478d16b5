"""The suite's guard (tests/conftest.py) fails a test that leaves a bus open or a node running."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a pytest session of its own that starts nodes

REPO = Path(__file__).resolve().parents[1]

INNER_TESTS = """
import subprocess, sys, time
import can, psutil
from can.interfaces.virtual import VirtualBus

def test_closes_its_bus():
    with can.Bus(interface="virtual", channel="guard-ok"):
        pass

def test_leaks_a_bus():
    bus = can.Bus(interface="virtual", channel="guard-leak")
    bus.send(can.Message(arbitration_id=1))

class RefusingBus(VirtualBus):  # refuses its options before the base constructor, as buses do
    def __init__(self, channel):
        if channel != "ok":
            raise ValueError(f"channel {channel!r} refused")
        super().__init__(channel=channel)

def test_a_bus_that_fails_to_open_is_no_leak():
    try:
        RefusingBus("bad")
    except ValueError:
        pass

def test_leaks_a_node():
    proc = subprocess.Popen([sys.executable, "-m", "rig_emulator", "--rig", "lab",
                             "--bus", "virtual"], stderr=subprocess.DEVNULL)
    child = psutil.Process(proc.pid)
    for _ in range(3000):  # until it runs the node (liveness bound only)
        if "rig_emulator" in child.cmdline():
            break
        time.sleep(0.01)

def test_waits_for_its_node():
    done = subprocess.run([sys.executable, "-m", "rig_emulator", "--help"],
                          capture_output=True, check=False)
    assert done.returncode == 0

def test_leaks_an_orphan():  # the shell exits at once: its child is reparented, still running
    subprocess.run(["sh", "-c", f"{sys.executable} -c 'import time; time.sleep(120)' &"],
                   check=True)

def test_after_the_leaks_all_is_clean():
    assert not [p for p in psutil.Process().children(recursive=True)
                if "rig_emulator" in " ".join(p.cmdline())]
"""


def test_the_guard_names_each_leak_and_only_the_leaks(tmp_path: Path) -> None:
    (tmp_path / "conftest.py").write_text((REPO / "tests" / "conftest.py").read_text())
    (tmp_path / "test_inner.py").write_text(textwrap.dedent(INNER_TESTS))
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rE", str(tmp_path)],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300, check=False,
    )  # fmt: skip
    out = done.stdout
    assert done.returncode == 1, out
    assert "7 passed, 3 errors" in out, out
    errors = [line for line in out.splitlines() if line.startswith("ERROR ")]
    assert len(errors) == 3, out
    (bus_line,) = [e for e in errors if "test_leaks_a_bus" in e]
    assert "VirtualBus" in bus_line and "open" in bus_line
    (node_line,) = [e for e in errors if "test_leaks_a_node" in e]
    assert "python -m rig_emulator" in node_line and "running" in node_line
    (orphan_line,) = [e for e in errors if "test_leaks_an_orphan" in e]
    assert "time.sleep(120)" in orphan_line and "still running" in orphan_line
