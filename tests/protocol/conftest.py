"""Shared fixtures for the protocol tests: free loopback ports, child processes, zenoh buses."""

from __future__ import annotations

import os
import queue
import socket
import subprocess
import sys
import threading
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

#: safety net only: a child that says nothing for this long has failed (not a timing assertion)
CHILD_TIMEOUT_S = 30.0


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0, read, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture
def endpoint() -> str:
    """A fresh ``tcp/127.0.0.1:<port>`` rendezvous endpoint, so tests never meet each other."""
    return f"tcp/127.0.0.1:{free_loopback_port()}"


@pytest.fixture
def channel() -> str:
    """A channel name of this test alone (its private mesh is found by name)."""
    return f"t_{uuid.uuid4().hex[:10]}"


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["CI"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Child:
    """A subprocess whose stdout lines are read by a thread, so reads can time out."""

    def __init__(
        self,
        argv: Sequence[str],
        cwd: Path | None = None,
        env: dict[str, str] | None = None,
        pass_fds: Sequence[int] = (),
    ) -> None:
        self.argv = list(argv)
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**child_env(), **(env or {})},
            cwd=cwd,
            pass_fds=tuple(pass_fds),
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def expect(self, prefix: str, timeout_s: float = CHILD_TIMEOUT_S) -> str:
        """The first stdout line starting with ``prefix`` (fails if the child exits first)."""
        while True:
            try:
                line = self.lines.get(timeout=timeout_s)
            except queue.Empty:
                self.kill()
                pytest.fail(f"{self.argv[:4]}: no {prefix!r} line; stderr: {self.stderr()}")
            if line is None:
                self.proc.wait()
                pytest.fail(
                    f"{self.argv[:4]} exited {self.proc.returncode} before {prefix!r}; "
                    f"stdout: {self.seen[-5:]}; stderr: {self.stderr()}"
                )
            self.seen.append(line)
            if line.startswith(prefix):
                return line

    def write(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def wait(self, timeout_s: float = CHILD_TIMEOUT_S) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"{self.argv[:4]} did not exit within {timeout_s} s")

    def stderr(self) -> str:
        if self.proc.poll() is None or self.proc.stderr is None:
            return "<still running>"
        return self.proc.stderr.read()[-2000:]

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def spawn() -> Iterator[Callable[..., Child]]:
    """Start child processes (``spawn(argv, cwd=, env=, pass_fds=)``; ``env`` adds to the
    test's environment); any still running at teardown is killed."""
    children: list[Child] = []

    def _spawn(
        argv: Sequence[str],
        cwd: Path | None = None,
        env: dict[str, str] | None = None,
        pass_fds: Sequence[int] = (),
    ) -> Child:
        child = Child(argv, cwd=cwd, env=env, pass_fds=pass_fds)
        children.append(child)
        return child

    yield _spawn
    for child in children:
        child.kill()
        for stream in (child.proc.stdin, child.proc.stdout, child.proc.stderr):
            if stream is not None:
                stream.close()


@pytest.fixture
def python() -> str:
    return sys.executable
