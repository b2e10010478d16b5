"""Helpers of the tests alone: the commands as their users start them, and what a run leaves.

Every process a test starts gets :func:`env`: this tree first on the path (an installed copy of the
package elsewhere never answers for it) and ``CI=1`` (rerun spawns no viewer). What a run folder
holds is read with the tools its users have: ``can.LogReader`` and the project's DBC for
``can.log`` (:func:`bench.pytest_plugin.decoded`), ``rerun rrd verify`` for ``run.rrd``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path
from typing import Any

import psutil

from bench.pytest_plugin import read_frames
from protocol import codec

REPO = Path(__file__).resolve().parents[1]
DB = codec.load()


def scenario_toml(
    name: str,
    *,
    duration_s: float = 1.6,
    position_mm: float = 199.9,
    start_mm: float = 200.0,
    load_kN: float = 0.0,
    final_error_mm_max: float | None = 100.0,
) -> str:
    """A lab-rig scenario of a few lockstep steps at 1 mm/s; by default it starts inside the
    0.5 mm settle band, so a short run can pass (``final_error_mm_max=None``: no ``[expect]``)."""
    expect = (
        ""
        if final_error_mm_max is None
        else f"[expect]\nfinal_error_mm_max = {final_error_mm_max}\n"
    )
    return (
        textwrap.dedent(f"""\
        name = "{name}"
        description = "test scenario"
        rig = "lab"
        duration_s = {duration_s}
        [start]
        position_mm = {position_mm}
        [trajectory]
        start_mm = {start_mm}
        [[trajectory.speed]]
        at_s = 0.0
        mm_per_s = 1.0
        [[load]]
        at_s = 0.0
        force_kN = {load_kN}
        """)
        + expect
    )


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


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def popen_bench(
    *args: str, output: bool = True, sigint_ignored: bool = False
) -> subprocess.Popen[str]:
    """``python -m bench ARGS`` started, not awaited (stdout/stderr piped, or discarded).

    :param sigint_ignored: start it with SIGINT ignored, as a script's background job starts.
    """
    stream = subprocess.PIPE if output else subprocess.DEVNULL
    return subprocess.Popen(
        [sys.executable, "-m", "bench", *args],
        env=env(),
        cwd=REPO,
        text=True,
        stdout=stream,
        stderr=stream,
        stdin=subprocess.DEVNULL,
        preexec_fn=_ignore_sigint if sigint_ignored else None,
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


def realtime_run_under_way(
    out: Path, *, output: bool = True, sigint_ignored: bool = False
) -> tuple[subprocess.Popen[str], list[psutil.Process]]:
    """``bench run exp1`` in realtime, three processes on a zenoh channel of its own, once it is
    under way (:func:`wait_under_way`): the bench and its node processes, for a test to stop."""
    bench_proc = popen_bench(
        "run", "exp1", "--bus", f"zenoh:rt_{uuid.uuid4().hex[:8]}", "--out", str(out),
        "--mode", "realtime", "--quiet", output=output, sigint_ignored=sigint_ignored,
    )  # fmt: skip
    try:
        return bench_proc, wait_under_way(bench_proc, out, size=20_000)
    except BaseException:
        bench_proc.kill()
        bench_proc.communicate()
        raise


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


#: The fork server of :class:`CommandForks`: it imports the command-line modules once, then runs
#: each request (one JSON line: module, argv as hex bytes, cwd, timeout_s) in a fork of itself
#: exactly as ``python -m MODULE ARGS`` would (``runpy``, ``sys.argv`` decoded as the interpreter
#: decodes it, the traceback of an uncaught exception on stderr), and answers one JSON line.
FORK_SERVER = r"""
import json, os, runpy, signal, sys, tempfile, time
import bench.cli, controller.cli, rig_emulator.cli  # the start-up every request shares
import bench.report.run_report, bench.run.runner, bench.scenario.load  # their lazy ones
import controller.node, protocol.bus
import rig_emulator.node, rig_emulator.params, rig_emulator.plant_faults

def child(req, out_fd, err_fd):
    code = 1
    try:
        os.chdir(req["cwd"])
        os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        sys.argv = [req["module"], *(os.fsdecode(bytes.fromhex(a)) for a in req["args"])]
        runpy.run_module(req["module"], run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as stop:
        if stop.code is None or isinstance(stop.code, int):
            code = stop.code or 0
        else:
            print(stop.code, file=sys.stderr)
    except BaseException:
        sys.excepthook(*sys.exc_info())
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)

for line in sys.stdin:
    req = json.loads(line)
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush()
        pid = os.fork()
        if pid == 0:
            child(req, out.fileno(), err.fileno())
        deadline = time.monotonic() + req["timeout_s"]
        while (done := os.waitpid(pid, os.WNOHANG))[0] == 0 and time.monotonic() < deadline:
            time.sleep(0.002)
        if done[0] == 0:  # liveness guard: a command that never ends
            os.kill(pid, signal.SIGKILL)
            done = os.waitpid(pid, 0)
        out.seek(0)
        err.seek(0)
        answer = {"code": os.waitstatus_to_exitcode(done[1]), "stdout": out.read().hex(),
                  "stderr": err.read().hex()}
    print(json.dumps(answer), flush=True)
"""


class CommandForks:
    """``python -m MODULE ARGS`` for ``bench``, ``rig_emulator`` and ``controller``, each in a
    process of its own, forked from one that has imported them (no interpreter start-up each).

    For the many bad-input cases of one command line; a test of the start-up itself (how the
    interpreter decodes ``sys.argv``, the entry point) starts a real ``python -m``.
    """

    def __init__(self) -> None:
        self._server = subprocess.Popen(
            [sys.executable, "-c", FORK_SERVER],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env(),
            cwd=REPO,
            text=True,
        )

    def run(
        self, module: str, *args: str | bytes, timeout_s: float = 120.0, cwd: Path = REPO
    ) -> subprocess.CompletedProcess[bytes]:
        assert self._server.stdin is not None and self._server.stdout is not None
        raw = [a if isinstance(a, bytes) else os.fsencode(a) for a in args]
        request = {"module": module, "args": [a.hex() for a in raw], "cwd": str(cwd)}
        self._server.stdin.write(json.dumps({**request, "timeout_s": timeout_s}) + "\n")
        self._server.stdin.flush()
        answer = self._server.stdout.readline()
        assert answer, f"the fork server ended (exit {self._server.poll()})"
        got = json.loads(answer)
        return subprocess.CompletedProcess(
            [module, *raw], got["code"], bytes.fromhex(got["stdout"]), bytes.fromhex(got["stderr"])
        )

    def bench(self, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
        """``python -m bench ARGS``, its output as text."""
        done = self.run("bench", *args, timeout_s=timeout_s)
        return subprocess.CompletedProcess(
            done.args, done.returncode, done.stdout.decode(), done.stderr.decode()
        )

    def close(self) -> None:
        if self._server.stdin is not None:
            self._server.stdin.close()
        try:
            self._server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self._server.kill()
            self._server.wait()
        if self._server.stdout is not None:
            self._server.stdout.close()
