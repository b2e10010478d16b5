"""Helpers for the rig emulator tests: a fake bench + controller that builds frames for RigNode."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import can
import pytest

from protocol import codec
from rig_emulator.node import RigNode
from rig_emulator.params import load_rig


@dataclass
class Peers:
    """The bench and the controller, as frame factories (their own E2E counters), and a decoder."""

    node: RigNode
    period_ms: float = 80.0
    mode: str = "Lockstep"
    db: codec.ProtocolDatabase = field(default_factory=codec.load)

    def __post_init__(self) -> None:
        self.bench = codec.Transmitter(self.db)
        self.ctl = codec.Transmitter(self.db)
        self.rx = codec.Receiver(self.db)
        self.last_thrust = -1  # the last step whose ThrustCmd this fake controller delivered

    def now(self, k: int, offset_s: float = 0.0) -> float:
        return 1000.0 + k * self.period_ms * 1e-3 + offset_s

    def sync(self, k: int, offset_s: float = 0.0) -> dict[str, dict[str, Any]]:
        """BenchSync(k) as the bench sends it: Run when it has ThrustCmd(k-1), else RunNoCommand."""
        command = "Run" if self.last_thrust >= k - 1 else "RunNoCommand"
        msg = self.bench.message(
            "BenchSync",
            {"RunMode": self.mode, "SyncCommand": command, "Step": k, "Period": self.period_ms},
        )
        return self.decode(self.node.on_frame(msg, self.now(k, offset_s)))

    def stop(self) -> dict[str, dict[str, Any]]:
        msg = self.bench.message(
            "BenchSync",
            {"RunMode": self.mode, "SyncCommand": "Stop", "Step": 0, "Period": self.period_ms},
        )
        return self.decode(self.node.on_frame(msg, 0.0))

    def thrust_msg(self, k: int, mpa: float, enable: int = 1, mask: int = 1) -> can.Message:
        return self.ctl.message(
            "ThrustCmd",
            {
                "ThrustEnable": enable,
                "Step": codec.step16(k),
                "ThrustPressure": mpa,
                "GroupMask": mask,
            },
        )

    def thrust(
        self, k: int, mpa: float, enable: int = 1, mask: int = 1, offset_s: float = 0.0
    ) -> None:
        assert (
            self.node.on_frame(self.thrust_msg(k, mpa, enable, mask), self.now(k, offset_s)) == []
        )
        self.last_thrust = max(self.last_thrust, k)

    def heartbeat(self, k: int = 0) -> None:
        msg = self.ctl.message(
            "Heartbeat_Controller",
            {
                "NodeState": "Running",
                "AliveCounter": k % 16,
                "Reason": "None",
                "CrcErrors": 0,
                "CounterErrors": 0,
                "RejectedFrames": 0,
            },
        )
        self.node.on_frame(msg, self.now(k))

    def load(self, k: int, kn: float, offset_s: float = 0.0) -> None:
        msg = self.bench.message(
            "LoadCmd", {"LoadEnable": 1, "Step": codec.step16(k), "LoadForce": kn}
        )
        self.node.on_frame(msg, self.now(k, offset_s))

    def decode(self, out: list[can.Message]) -> dict[str, dict[str, Any]]:
        """Frames by name (RigTruth by its multiplexer value); asserts every frame decodes."""
        result: dict[str, dict[str, Any]] = {}
        for msg in out:
            d = self.rx.accept(msg)
            assert d is not None, self.rx.stats.last_error
            key = d.name if d.name != "RigTruth" else f"RigTruth.{d.signals['TruthMux']}"
            result[key] = d.signals
        result["_order"] = {"names": [self.db.message_by_id(m.arbitration_id).name for m in out]}
        return result

    def step(self, k: int, mpa: float, **kw: Any) -> dict[str, dict[str, Any]]:
        """A healthy lockstep period: SYNC(k), then the controller's heartbeat and ThrustCmd(k)."""
        out = self.sync(k)
        self.heartbeat(k)
        self.thrust(k, mpa, **kw)
        return out


@pytest.fixture
def peers() -> Peers:
    return Peers(RigNode(load_rig("lab"), start_position_m=0.2))
