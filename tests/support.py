"""Helpers of the tests alone: the commands as their users start them, and what a run leaves.

Every process a test starts gets :func:`env`: this tree first on the path (an installed copy of the
package elsewhere never answers for it) and ``CI=1`` (rerun spawns no viewer). What a run folder
holds is read with the tools its users have: ``can.LogReader`` and the project's DBC for
``can.log`` (:func:`bench.pytest_plugin.decoded`), ``rerun rrd verify`` for ``run.rrd``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import psutil

from bench.pytest_plugin import read_frames
from protocol import codec

REPO = Path(__file__).resolve().parents[1]
DB = codec.load()


def env(**extra: str) -> dict[str, str]:
    """The environment of every process a test starts: this tree first on the path, CI=1."""
    out = dict(os.environ)
    out["PYTHONPATH"] = os.pathsep.join([str(REPO), out.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out["CI"] = "1"
    out.update(extra)
    return out


def run_module(
    module: str, *args: str | bytes, timeout_s: float = 300.0, cwd: Path = REPO
) -> subprocess.CompletedProcess[bytes]:
    """``python -m MODULE ARGS`` to its end (bounded), output as bytes."""
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        env=env(),
        cwd=cwd,
        timeout=timeout_s,
        stdin=subprocess.DEVNULL,
        check=False,
    )


def bench(*args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess[str]:
    """``python -m bench ARGS`` to its end (bounded), output as text."""
    return subprocess.run(
        [sys.executable, "-m", "bench", *args],
        capture_output=True,
        text=True,
        env=env(),
        cwd=REPO,
        timeout=timeout_s,
        stdin=subprocess.DEVNULL,
        check=False,
    )


def popen_bench(*args: str, output: bool = True) -> subprocess.Popen[str]:
    """``python -m bench ARGS`` started, not awaited (stdout/stderr piped, or discarded)."""
    stream = subprocess.PIPE if output else subprocess.DEVNULL
    return subprocess.Popen(
        [sys.executable, "-m", "bench", *args],
        env=env(),
        cwd=REPO,
        text=True,
        stdout=stream,
        stderr=stream,
        stdin=subprocess.DEVNULL,
    )


def wait_under_way(
    bench_proc: subprocess.Popen[str], out: Path, size: int = 30_000
) -> list[psutil.Process]:
    """The bench's node processes, once both run and ``can.log`` holds ``size`` bytes.

    Liveness bound only: the run must get there; how fast it does decides nothing.
    """
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        log = out / "can.log"
        children = psutil.Process(bench_proc.pid).children(recursive=True)
        if log.exists() and log.stat().st_size > size and len(children) >= 2:
            return children
        assert bench_proc.poll() is None, bench_proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the run never got under way")


def summary(folder: Path) -> dict[str, Any]:
    """The run's ``summary.json``."""
    return dict(json.loads((folder / "summary.json").read_text()))


def log_reads(folder: Path) -> int:
    """How many frames the run's ``can.log`` holds; every one of them decodes with the DBC."""
    frames = read_frames(folder)
    for msg in frames:
        DB.decode(msg.arbitration_id, msg.data)
    return len(frames)


def rrd_verifies(folder: Path) -> None:
    """``rerun rrd verify`` accepts the run's ``run.rrd``."""
    verify = subprocess.run(
        ["rerun", "rrd", "verify", str(folder / "run.rrd")],
        capture_output=True,
        text=True,
        env=env(),
        timeout=120,
        check=False,
    )
    assert verify.returncode == 0, verify.stderr
