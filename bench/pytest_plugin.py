"""The HIL suite's pytest plugin (entry point ``pytest11: shield_hil``).

One suite for the emulated rig in CI and the real rig later. A test says what the bench's users
think — run this scenario with this controller and these faults, expect this verdict::

    def test_lugre_holds_the_site_tolerance_with_frame_loss(hil):
        run = hil.run("exp1", controller="lugre",
                      faults={"bus": {"rule": [{"message": "ThrustCmd", "drop_rate": 0.05}]}})
        assert run.outcome == "pass"
        assert run.metrics["max_error_after_settle_mm"] < 2.0

Options: ``--hil-bus virtual|zenoh|<interface>:<channel>`` (default ``virtual``),
``--hil-mode lockstep|realtime``, ``--hil-arm`` (required before anything is sent on a real
interface), ``--hil-out DIR`` (keep every run folder there; default: pytest's tmp_path).
Markers: ``realtime`` (runs against the wall clock; skipped unless ``--hil-mode realtime`` or
``--hil-realtime``), ``hardware`` (needs a real interface and ``--hil-arm``; skipped otherwise).

What a run left, read with the tools its users have: :func:`decoded` (``run.decoded(name)``) gives
the signals of every frame of one message in ``can.log``, decoded with the project's DBC;
:func:`expect_frame` waits on a bus for a frame of one message (a test that plays a node's peers,
with the ``hil_rig`` and ``hil_controller`` fixtures).
"""

from __future__ import annotations

import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import can
import pytest

from bench.run.runner import RunOptions, RunResult, run_scenario
from bench.scenario.load import Expect, Scenario, load_scenario, with_faults
from protocol import codec
from protocol.bus import is_real_interface, parse_bus_spec


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("shield_hil", "Shield HIL bench")
    group.addoption(
        "--hil-bus",
        default="virtual",
        help="bus of the HIL runs: virtual | zenoh | <interface>:<channel>",
    )
    group.addoption(
        "--hil-mode",
        default="lockstep",
        choices=["lockstep", "realtime"],
        help="lockstep (deterministic, fast) or realtime (80 ms of wall clock)",
    )
    group.addoption(
        "--hil-arm",
        action="store_true",
        help="allow sending on a real CAN interface (nothing is sent without it)",
    )
    group.addoption(
        "--hil-realtime",
        action="store_true",
        help="also run the tests marked realtime in a lockstep session",
    )
    group.addoption("--hil-out", default=None, help="keep every run folder under this directory")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "realtime: runs against the wall clock")
    config.addinivalue_line("markers", "hardware: needs a real CAN interface and --hil-arm")
    config.addinivalue_line("markers", "slow: long end-to-end runs (deselect: -m 'not slow')")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    bus = config.getoption("--hil-bus")
    realtime = config.getoption("--hil-mode") == "realtime" or config.getoption("--hil-realtime")
    real = is_real_interface(bus)
    armed = config.getoption("--hil-arm")
    for item in items:
        if "realtime" in item.keywords and not realtime:
            item.add_marker(
                pytest.mark.skip(
                    reason="needs the wall clock: run with --hil-mode realtime or --hil-realtime"
                )
            )
        if "hardware" in item.keywords and not (real and armed):
            why = (
                "needs --hil-bus <interface>:<channel> of a real CAN interface"
                if not real
                else "needs --hil-arm to send on the real interface"
            )
            item.add_marker(pytest.mark.skip(reason=why))


def read_frames(folder: Path) -> list[can.Message]:
    """Every frame of the run's ``can.log``, in order (``can.LogReader``)."""
    with can.LogReader(str(Path(folder) / "can.log")) as reader:
        return list(reader)


def decoded(folder: Path, name: str) -> list[dict[str, Any]]:
    """The signals of every ``name`` frame of the run's ``can.log``, in order, by the DBC."""
    db = codec.load()
    frame_id = db.frame_id(name)
    return [
        dict(db.decode(frame_id, msg.data).signals)
        for msg in read_frames(folder)
        if msg.arbitration_id == frame_id
    ]


def expect_frame(
    bus: can.BusABC, rx: codec.Receiver, name: str, within_s: float, **signals: Any
) -> codec.Decoded:
    """The first ``name`` frame on ``bus`` that ``rx`` accepts with these signal values.

    ``within_s`` bounds the wait (liveness only): fails naming the last ``name`` frame seen.
    """
    deadline = time.monotonic() + within_s
    seen = None
    while time.monotonic() < deadline:
        msg = bus.recv(0.05)
        got = rx.accept(msg) if msg is not None else None
        if got is not None and got.name == name:
            seen = got
            if all(got.signals.get(k) == v for k, v in signals.items()):
                return got
    raise AssertionError(f"no {name} with {signals} within {within_s} s; last seen: {seen}")


@dataclass(frozen=True)
class HilRun:
    """A finished run as a test sees it."""

    result: RunResult

    @property
    def outcome(self) -> str:
        """``pass``, ``fail``, ``config-error`` or ``error`` (docs/hil.md, "Outcomes")."""
        return self.result.outcome

    @property
    def verdict(self) -> str:
        return self.result.outcome

    @property
    def summary(self) -> dict[str, Any]:
        return self.result.summary

    @property
    def metrics(self) -> dict[str, Any]:
        return dict(self.result.summary["metrics"])

    @property
    def safety(self) -> dict[str, Any]:
        return dict(self.result.summary["safety"])

    @property
    def folder(self) -> Path:
        return self.result.folder

    @property
    def reasons(self) -> list[str]:
        return list(self.result.summary["reasons"])

    @property
    def failures(self) -> list[str]:
        return self.reasons

    def frames(self) -> list[can.Message]:
        """Every frame of the run's ``can.log``."""
        return read_frames(self.folder)

    def decoded(self, name: str) -> list[dict[str, Any]]:
        """The signals of every ``name`` frame of the run's ``can.log``, in order."""
        return decoded(self.folder, name)


class Hil:
    """Runs scenarios on the session's bus, in the session's mode, each in its own folder."""

    def __init__(self, *, bus: str, mode: str, arm: bool, out: Path, seed: int = 0) -> None:
        self.bus = bus
        self.mode = mode
        self.arm = arm
        self.out = out
        self.seed = seed

    def _bus_for_run(self, bus: str | None) -> str:
        bus = bus or self.bus
        spec = parse_bus_spec(bus)
        if spec.interface == "zenoh" and bus.strip() in ("zenoh", "zenoh:"):
            return f"zenoh:hil_{uuid.uuid4().hex[:8]}"  # one channel per run: runs never mix
        return bus

    @property
    def processes_bus(self) -> str:
        """A bus between OS processes: the session's, or zenoh when the session is virtual.

        Tests that kill a process need one (on ``virtual`` every node is a thread of pytest).
        """
        return "zenoh" if parse_bus_spec(self.bus).interface == "virtual" else self.bus

    def scenario(self, name_or_path: str, **changes: Any) -> Scenario:
        """A scenario with fields replaced (``duration_s=20``, ``expect=Expect(...)``)."""
        scenario = load_scenario(name_or_path)
        if "expect" in changes and isinstance(changes["expect"], dict):
            changes["expect"] = Expect(**changes["expect"])
        return replace(scenario, **changes)

    def run(
        self,
        scenario: str | Scenario,
        *,
        controller: str = "lugre",
        faults: dict[str, Any] | None = None,
        mode: str | None = None,
        seed: int | None = None,
        expect: dict[str, Any] | None = None,
        bus: str | None = None,
        **options: Any,
    ) -> HilRun:
        """Run ``scenario`` (name, path or :class:`Scenario`) and return the :class:`HilRun`."""
        if isinstance(scenario, str):
            scenario = load_scenario(scenario)
        if faults:
            scenario = with_faults(scenario, faults)
        if expect is not None:
            scenario = replace(scenario, expect=Expect(**expect))
        law = controller.replace(":", "_").replace(".", "_")
        folder = self.out / f"{scenario.name}_{law}_{uuid.uuid4().hex[:6]}"
        run_options = RunOptions(
            controller=controller,
            bus=self._bus_for_run(bus),
            mode=mode or self.mode,
            out=folder,
            arm=self.arm,
            seed=self.seed if seed is None else seed,
            **options,
        )
        return HilRun(run_scenario(scenario, run_options))


@pytest.fixture
def hil(request: pytest.FixtureRequest, tmp_path: Path) -> Hil:
    """Runs scenarios against the rig on the session's bus (``--hil-bus``)."""
    config = request.config
    out_opt = config.getoption("--hil-out")
    out = Path(out_opt) / request.node.name if out_opt else tmp_path
    out.mkdir(parents=True, exist_ok=True)
    return Hil(
        bus=config.getoption("--hil-bus"),
        mode=config.getoption("--hil-mode"),
        arm=config.getoption("--hil-arm"),
        out=out,
    )


@pytest.fixture
def hil_bus(request: pytest.FixtureRequest) -> str:
    """The bus spec of the session (``--hil-bus``)."""
    return str(request.config.getoption("--hil-bus"))


@dataclass
class NodeUnderTest:
    """A rig emulator or controller started alone, for a test that plays the other parts."""

    bus: str
    node: Any

    @property
    def alive(self) -> bool:
        return self.node.poll() is None


def _node_fixture(
    request: pytest.FixtureRequest, tmp_path: Path, module: str, args: list[str]
) -> Any:
    from bench.run.nodes import ProcessNode, python_module

    bus = request.config.getoption("--hil-bus")
    if parse_bus_spec(bus).interface == "virtual":  # a node of its own needs a real bus
        bus = f"zenoh:hil_{uuid.uuid4().hex[:8]}"
    arm = ["--arm"] if request.config.getoption("--hil-arm") and is_real_interface(bus) else []
    node = ProcessNode(
        module, python_module(module, [*args, "--bus", bus, *arm]), tmp_path / f"{module}.log"
    )
    node.start()
    return NodeUnderTest(bus, node)


@pytest.fixture
def hil_rig(request: pytest.FixtureRequest, tmp_path: Path):
    """The lab rig emulator as its own OS process; the test is the bench and the controller.

    Parametrise the rig with ``@pytest.mark.parametrize("hil_rig", ["machine"], indirect=True)``.
    """
    rig = getattr(request, "param", "lab")
    handle = _node_fixture(request, tmp_path, "rig_emulator", ["--rig", rig, "--exit-on-stop"])
    yield handle
    handle.node.stop(5.0)


@pytest.fixture
def hil_controller(request: pytest.FixtureRequest, tmp_path: Path):
    """A controller (``lugre`` unless parametrised) as its own OS process; the test is the rest."""
    law = getattr(request, "param", "lugre")
    handle = _node_fixture(
        request, tmp_path, "controller", ["--law", law, "--rig", "lab", "--exit-on-stop"]
    )
    yield handle
    handle.node.stop(5.0)
