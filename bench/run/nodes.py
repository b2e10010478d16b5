"""Starting, watching and stopping the rig emulator and the controller.

On the ``virtual`` bus in realtime both run in this process, each in a thread calling its
package's public ``main(argv)`` (in lockstep they run in the bench's own thread on the switchboard
of :mod:`bench.run.inprocess`); on every other bus each is its own OS process (``python -m
rig_emulator``, ``python -m controller``), started with ``subprocess`` (never ``fork``: zenoh and
rerun do not survive it) through :mod:`bench.run.child`, which ties it to the bench with
``PR_SET_PDEATHSIG`` so that a killed bench leaves no orphan. :func:`node_args` builds each node's
command line.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

EXIT_USAGE = 2  # a node that finds a bad input exits 2 with one line on stderr


@dataclass
class Death:
    """How a node ended, when the bench noticed."""

    node: str
    returncode: int | None
    step: int
    wall_s: float


class Node:
    """A rig or controller, as a process or a thread. ``poll()`` is None while it runs."""

    name: str

    def start(self) -> None:
        raise NotImplementedError

    def poll(self) -> int | None:
        raise NotImplementedError

    def stop(self, timeout_s: float) -> int | None:
        raise NotImplementedError

    @property
    def pid(self) -> int | None:
        return None

    def last_line(self) -> str:
        return ""


class ProcessNode(Node):
    """A node as its own OS process; its stdout and stderr go to ``log_path``."""

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        log_path: Path,
        env: dict[str, str] | None = None,
        pass_fds: Sequence[int] = (),
    ) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = Path(log_path)
        self.env = dict(env or {})  # added to this process's environment
        self.pass_fds = tuple(pass_fds)  # inherited by the child (e.g. its bus credential)
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: Any = None

    def start(self) -> None:
        self._log = open(self.log_path, "ab")  # closed in stop()
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **self.env}
        self._proc = subprocess.Popen(
            self.argv,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            pass_fds=self.pass_fds,
        )

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def last_line(self) -> str:
        """The last line the node wrote (its reason, when it exits 2)."""
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""

    def poll(self) -> int | None:
        return None if self._proc is None else self._proc.poll()

    def stop(self, timeout_s: float) -> int | None:
        """Wait for a clean exit, then SIGTERM, then SIGKILL."""
        if self._proc is None:
            return None
        try:
            for sig in (None, signal.SIGTERM, signal.SIGKILL):
                if self._proc.poll() is not None:
                    break
                if sig is not None:
                    self._proc.send_signal(sig)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self._proc.wait(timeout=timeout_s)
            return self._proc.poll()
        finally:
            if self._log is not None:
                self._log.close()
                self._log = None


class ThreadNode(Node):
    """A node running ``main(argv)`` in a thread of this process (the ``virtual`` bus)."""

    def __init__(self, name: str, main: Callable[..., int], argv: Sequence[str]) -> None:
        self.name = name
        self._main = main
        self.argv = list(argv)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.returncode: int | None = None
        self.error: BaseException | None = None

    def start(self) -> None:
        def target() -> None:
            try:
                self.returncode = int(self._main(self.argv, stop_event=self._stop) or 0)
            except BaseException as err:  # reported as the node's death, never swallowed silently
                self.error = err
                self.returncode = 1

        self._thread = threading.Thread(target=target, name=self.name, daemon=True)
        self._thread.start()

    def poll(self) -> int | None:
        if self._thread is None or self._thread.is_alive():
            return None
        return self.returncode if self.returncode is not None else 0

    def stop(self, timeout_s: float) -> int | None:
        """Wait for the node to end by itself, then ask it to stop."""
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                self._stop.set()
                self._thread.join(timeout_s)
        return self.poll()

    def last_line(self) -> str:
        return ""  # in this process: the node printed its reason on this process's stderr


def python_module(module: str, args: Sequence[str]) -> list[str]:
    """``python -m bench.run.child <this pid> module args``: the node dies with this process."""
    return [sys.executable, "-m", "bench.run.child", str(os.getpid()), module, *args]


def wait_all(nodes: Sequence[Node], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    for node in nodes:
        node.stop(max(0.1, deadline - time.monotonic()))


def rig_args(
    scenario: Any,
    rig_file: str,
    bus: str,
    *,
    seed: int,
    latency_s: float,
    faults_file: Path | None = None,
    diag_every: int = 1,
) -> list[str]:
    """Command line of the rig emulator for ``scenario``."""
    args = [
        "--rig",
        rig_file,
        "--bus",
        bus,
        "--start-position-mm",
        repr(scenario.start_position_mm),
        "--seed",
        str(seed),
        "--latency-s",
        repr(latency_s),
        "--exit-on-stop",
    ]
    if faults_file is not None:
        args += ["--faults", str(faults_file)]
    if diag_every != 1:
        args += ["--diag-every", str(diag_every)]
    return args


def controller_args(law: str, datasheet: str, bus: str, *, diag_every: int = 1) -> list[str]:
    """Command line of the controller: its own datasheet, never the emulator's rig file."""
    args = ["--law", law, "--datasheet", datasheet, "--bus", bus, "--exit-on-stop"]
    if diag_every != 1:
        args += ["--diag-every", str(diag_every)]
    return args


def make_nodes(
    plans: Sequence[tuple[str, str, list[str]]], *, in_process: bool, folder: Path
) -> list[Node]:
    """``(name, module, argv)`` each as a thread (virtual bus) or an OS process (logs in folder)."""
    made: list[Node] = []
    for name, module, args in plans:
        if in_process:
            main = importlib.import_module(f"{module}.cli").main
            made.append(ThreadNode(name, main, args))
        else:
            made.append(ProcessNode(name, python_module(module, args), folder / f"{name}.log"))
    return made
