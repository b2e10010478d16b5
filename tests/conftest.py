"""Suite-wide guard: a test must shut down every CAN bus it opens and end every node it starts.

A bus left open keeps its threads and sessions (a zenoh session left open can hang the
interpreter's exit); a node process left running keeps talking on the bus of the next test. The
autouse fixture below fails the test that leaked either, names what leaked, then cleans it up so
that the next test starts clean.

Buses: every ``can.BusABC`` constructed during the test is tracked (python-can's subclasses call
the base constructor last, so a bus whose constructor raised is not tracked) and must be shut
down by the test's end. Nodes: child processes running ``python -m <node>`` for the project's
node modules that the test started and left running. Orphans: any process the test body started
(it inherited ``PYTEST_CURRENT_TEST`` naming this test's call) that still runs after the test,
wherever it was reparented: killing a wrapper (``timeout``, a shell) leaves its child spinning.

Hypothesis runs under the ``ci`` profile when ``CI`` is set (derandomized: every run draws the same
examples, whichever worker runs the test) and never with a deadline: how long an example takes on a
loaded machine decides nothing.

Shared by the tests: ``paper_runs``, the shipped scenarios with a built-in controller run once per
session, for the tests that each read a different part of the same run; ``forks``, command lines
run each in a process forked from one that imported them (:class:`tests.support.CommandForks`).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import psutil
import pytest
from hypothesis import settings

from bench.pytest_plugin import Hil, HilRun
from tests.support import CommandForks

if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:  # started as a background job: the tools the
    signal.signal(signal.SIGINT, signal.default_int_handler)  # tests stop by SIGINT inherit it

settings.register_profile("default", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True, database=None)
settings.load_profile("ci" if os.environ.get("CI") else "default")

NODE_MODULES = frozenset({"rig_emulator", "controller", "bench", "protocol.zenoh_hub"})

_tracked: list[list[can.BusABC]] = []  # the buses opened by the running test (a stack of one)


def _tracking_init(original: Any) -> Any:
    def tracking_init(self: can.BusABC, *args: Any, **kwargs: Any) -> None:
        original(self, *args, **kwargs)
        if _tracked:
            _tracked[-1].append(self)

    return tracking_init


@pytest.fixture(scope="session", autouse=True)
def _track_buses() -> Iterator[None]:
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(can.BusABC, "__init__", _tracking_init(can.BusABC.__init__))
        yield


def node_module(process: psutil.Process) -> str | None:
    """The project node module ``process`` runs (``python -m MODULE``), else None."""
    with contextlib.suppress(psutil.Error):
        argv: list[str] = process.cmdline()
        for flag, module in itertools.pairwise(argv):
            if flag == "-m" and module in NODE_MODULES:
                return module
    return None


def _running_nodes(me: psutil.Process, before: set[int]) -> list[tuple[psutil.Process, str]]:
    found = []
    for child in me.children(recursive=True):
        with contextlib.suppress(psutil.Error):
            if child.pid in before or child.status() == psutil.STATUS_ZOMBIE:
                continue
            if (module := node_module(child)) is not None:
                found.append((child, module))
    return found


ORPHAN_GRACE_S = 10.0  # liveness only: a process the test just ended may take a moment to go


def _started_by(marker: bytes) -> list[psutil.Process]:
    """Running processes whose environment says they were started in the call named by
    ``marker`` (``PYTEST_CURRENT_TEST=<nodeid> (call)``); Linux ``/proc`` only."""
    found = []
    for entry in Path("/proc").iterdir() if Path("/proc/self/environ").exists() else ():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if marker not in (entry / "environ").read_bytes().split(b"\0"):
                continue
            process = psutil.Process(int(entry.name))
            if process.status() != psutil.STATUS_ZOMBIE:
                found.append(process)
        except (OSError, psutil.Error):
            continue
    return found


def _orphans(nodeid: str) -> list[psutil.Process]:
    marker = f"PYTEST_CURRENT_TEST={nodeid} (call)".encode()
    left = _started_by(marker)
    if left:
        _, left = psutil.wait_procs(left, timeout=ORPHAN_GRACE_S)
    return [p for p in left if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


def _describe(process: psutil.Process) -> str:
    with contextlib.suppress(psutil.Error):
        return f"process {process.pid} ({' '.join(process.cmdline())[:80]}) still running"
    return f"process {process.pid} still running"


@pytest.fixture(autouse=True)
def no_leaked_bus_or_node(request: pytest.FixtureRequest) -> Iterator[None]:
    """Fail the test if it leaves a bus open, a node running or any process it started."""
    me = psutil.Process()
    before = {child.pid for child in me.children(recursive=True)}
    opened: list[can.BusABC] = []
    _tracked.append(opened)
    try:
        yield
    finally:
        _tracked.remove(opened)
    buses = [bus for bus in opened if not getattr(bus, "_is_shutdown", True)]
    nodes = _running_nodes(me, before)
    leaks = [f"{type(bus).__name__} {getattr(bus, 'channel_info', '?')!r} open" for bus in buses]
    leaks += [f"node process {proc.pid} (python -m {module}) running" for proc, module in nodes]
    for bus in buses:
        with contextlib.suppress(Exception):
            bus.shutdown()
    for process, _ in nodes:
        with contextlib.suppress(psutil.Error):
            process.kill()
    psutil.wait_procs([process for process, _ in nodes], timeout=30)
    orphans = _orphans(request.node.nodeid)
    leaks += [_describe(process) for process in orphans]
    for process in orphans:
        with contextlib.suppress(psutil.Error):
            process.kill()
    if leaks:
        pytest.fail("the test leaked: " + "; ".join(leaks), pytrace=False)


class PaperRuns:
    """Each (scenario, controller) run once on the session's bus (seed 0, no ``run.rrd``)."""

    def __init__(self, hil: Hil) -> None:
        self._hil = hil
        self._runs: dict[tuple[str, str], HilRun] = {}

    def get(self, scenario: str, controller: str) -> HilRun:
        key = (scenario, controller)
        if key not in self._runs:
            self._runs[key] = self._hil.run(scenario, controller=controller, record_rrd=False)
        return self._runs[key]


@pytest.fixture(scope="session")
def paper_runs(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> PaperRuns:
    """The shipped scenarios with the built-in controllers, each run once per session."""
    config = request.config
    return PaperRuns(
        Hil(
            bus=config.getoption("--hil-bus"),
            mode=config.getoption("--hil-mode"),
            arm=config.getoption("--hil-arm"),
            out=tmp_path_factory.mktemp("paper_runs"),
        )
    )


@pytest.fixture(scope="session")
def forks() -> Iterator[CommandForks]:
    """``forks.run(module, *args)``: ``python -m MODULE ARGS`` without an interpreter start-up."""
    commands = CommandForks()
    yield commands
    commands.close()
