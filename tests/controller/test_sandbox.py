"""The law host: a user's law in its own process, bounded in time and memory, never an orphan."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

from controller.api import Measurement, Reference
from controller.config import load_config
from controller.sandbox import LawError, LawOverrunError, SandboxedLaw

REPO = Path(__file__).resolve().parents[2]
LAWS = "tests.controller.misbehaving_laws"
PLANT = load_config("lab").plant_spec()


def _steps(law: SandboxedLaw, n: int, dt_s: float = 0.08) -> None:
    state = law.initial_state(Measurement(0.0, 0.2, 0.0, 0.0), Reference(0.2, 1e-3))
    for k in range(1, n + 1):
        state, _ = law.step(state, Measurement(k * dt_s, 0.2, 0.0, dt_s), Reference(0.2, 1e-3))


@pytest.mark.parametrize(
    ("name", "error", "says"),
    [
        ("Raises", LawError, "ZeroDivisionError: the user's law divided by zero"),
        ("ReturnsGarbage", LawError, "step() returned str"),
        ("Exits", LawError, "its process ended (exit code 3)"),
        ("EatsMemory", LawError, "MemoryError"),
        ("Sleeps", LawOverrunError, "the budget is one period, 80 ms"),
    ],
)
def test_what_the_law_does_is_named(name: str, error: type[Exception], says: str) -> None:
    law = SandboxedLaw(f"{LAWS}:{name}", PLANT, {})
    try:
        with pytest.raises(error) as caught:
            _steps(law, 6)
        assert says in str(caught.value)
        other = SandboxedLaw(f"{LAWS}:Prints", PLANT, {})
        _steps(other, 2)  # the node goes on with another law
        other.close()
    finally:
        law.close()


def test_the_budget_is_the_period_the_bench_runs() -> None:
    law = SandboxedLaw(f"{LAWS}:Sleeps", PLANT, {})  # sleeps 1 s from its fourth step
    try:
        with pytest.raises(LawOverrunError, match="the budget is one period, 40 ms"):
            _steps(law, 6, dt_s=0.04)
    finally:
        law.close()


def test_after_a_crash_the_next_run_gets_a_fresh_host() -> None:
    law = SandboxedLaw(f"{LAWS}:Exits", PLANT, {})
    try:
        with pytest.raises(LawError):
            _steps(law, 6)
        _steps(law, 2)  # a new run (initial_state) starts a new host: three good steps again
    finally:
        law.close()


def test_a_spinning_law_dies_with_its_killed_node() -> None:
    script = (
        "import os, signal, sys\n"
        "from controller.config import load_config\n"
        "from controller.sandbox import SandboxedLaw\n"
        f"law = SandboxedLaw('{LAWS}:Spins', load_config('lab').plant_spec(), {{}}, "
        "budget_s=3600.0)\n"
        "print(law._proc.pid, flush=True)\n"
        "from controller.api import Measurement, Reference\n"
        "s = law.initial_state(Measurement(0, 0.2, 0, 0), Reference(0.2, 0.001))\n"
        "for k in range(3):\n"
        "    s, _ = law.step(s, Measurement(0.08 * (k + 1), 0.2, 0, 0.08), Reference(0.2, 0.001))\n"
        "law._send({'op': 'step', 'm': [1, 0.2, 0, 0.08], 'r': [0.2, 0.001, 0]})  # it spins now\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        timeout=60,
    )
    host = int(proc.stdout.split()[0])
    with pytest.raises(psutil.NoSuchProcess):
        psutil.Process(host).wait(timeout=10)  # liveness guard: it is gone at once
        psutil.Process(host)
