"""Starting, watching and stopping the rig emulator and the controller.

On the ``virtual`` bus both run in this process, each in a thread calling its package's public
``main(argv)``; on every other bus each is its own OS process (``python -m rig_emulator``,
``python -m controller``), started with ``subprocess`` (never ``fork``: zenoh and rerun do not
survive it) and tied to the bench with ``PR_SET_PDEATHSIG`` so that a killed bench leaves no orphan.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec: keep it tiny
    # SIGKILL, not SIGTERM: with its bench gone a node has nobody to report to, and a clean
    # zenoh shutdown whose peers vanished was seen to hang past 10 s (an orphan)
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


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


class ProcessNode(Node):
    """A node as its own OS process; its stdout and stderr go to ``log_path``."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path,
                 env: dict[str, str] | None = None, pass_fds: Sequence[int] = ()) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = Path(log_path)
        self.env = dict(env or {})  # added to this process's environment
        self.pass_fds = tuple(pass_fds)  # inherited by the child (e.g. its bus credential)
        self._proc: subprocess.Popen[bytes] | None = None
        self._log = None

    def start(self) -> None:
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **self.env}
        self._proc = subprocess.Popen(
            self.argv, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=env, pass_fds=self.pass_fds, preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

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


def python_module(module: str, args: Sequence[str]) -> list[str]:
    return [sys.executable, "-m", module, *args]


def wait_all(nodes: Sequence[Node], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    for node in nodes:
        node.stop(max(0.1, deadline - time.monotonic()))
