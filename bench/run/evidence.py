"""What the bench knows of a run, from the frames alone: one handler per message (a table).

Frames of one sender keep their order (docs/hil.md "Lockstep"). So step k of a lockstep run is over
for the rig when its ``RigPressures(k)`` or its ``Status_Rig`` "answered k" arrived (its
``RigFeedback(k)`` came before them, or was lost), and for the controller when its last diagnostics
of step k (``DiagMux`` State), its ``Status_Controller`` "answered k" or a ``ThrustCmd(k)`` with
enable 0 (no diagnostics follow one) arrived; on a step whose diagnostics are not due (k % N != 0
with ``--diag-every N``, docs/hil.md "Frame rates") its ``ThrustCmd(k)`` is its last frame of
the step, so it ends the step whatever its enable. The bench never waits for ``RigTruth``, the
diagnostics of a step that does not send them, or a heartbeat. The bench's own frames come back
from the bus in the order it sent them: a later frame back before ``BenchSync(k)`` proves that
sync lost.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from bench.record.columns import StepColumn, StepRecords
from protocol import codec

NEVER = math.inf
_OWN_STEP = frozenset({"BenchSync", "Status_Rig", "Status_Controller"})  # not an answer's Step


@functools.cache
def _sender(name: str) -> str:
    """Who sends message ``name``: rig, controller or bench (as :attr:`Evidence.heard_at` says)."""
    if name in ("ThrustCmd", "ControllerDiag"):
        return "controller"
    if name.startswith("Rig"):
        return "rig"
    return name.removeprefix("Heartbeat_").removeprefix("Status_").lower()


_SATURATION = {"None": 0, "Lower": 1, "Upper": 2}  # ControllerDiag.ThrustSaturation


@dataclass
class StepData:
    """Per step, what the bench measured (columns keyed by step: a lost frame leaves a hole;
    :mod:`bench.record.columns` keeps them in arrays sized for the run's ``steps``)."""

    steps: int = 0
    position_mm: StepColumn = field(init=False)
    thrust_active: StepColumn = field(init=False)  # 0 / 1
    end_stop: StepColumn = field(init=False)  # 0 / 1
    command: StepRecords = field(init=False)  # (enable 0 / 1, MPa, group mask)
    gauge_thrust_MPa: StepColumn = field(init=False)
    load_kN: StepColumn = field(init=False)  # what the bench commanded
    dut_desired_mm: StepColumn = field(init=False)
    dut_saturation: StepColumn = field(init=False)

    def __post_init__(self) -> None:
        n = self.steps
        self.position_mm = StepColumn(n)
        self.thrust_active = StepColumn(n)
        self.end_stop = StepColumn(n)
        self.command = StepRecords(3, n)
        self.gauge_thrust_MPa = StepColumn(n)
        self.load_kN = StepColumn(n)
        self.dut_desired_mm = StepColumn(n)
        self.dut_saturation = StepColumn(n)


class Evidence:
    """Consumes decoded frames; the loop asks it whether a step is over."""

    def __init__(self, diag_every: int = 1, steps: int = 0) -> None:
        self.step = 0  # the step being run
        self.diag_every = diag_every  # the controller sends ControllerDiag when k % this == 0
        self.data = StepData(steps)
        self.rig_done = -1
        self.controller_done = -1
        self.rig_gone = False
        self.controller_gone = False
        self.sync_sent = StepColumn(steps)  # 1: back from the bus; 0: proven lost
        self.last_feedback_step = -1
        self.last_thrust_step = -1
        self.thrust_at = StepColumn(steps)  # wall time a ThrustCmd arrived (latency)
        self.feedback_at = StepColumn(steps)  # wall time a RigFeedback first arrived
        self.peers: dict[str, str] = {}  # node -> last NodeState
        self.peer_reason: dict[str, str] = {}
        self.heard_at: dict[str, float] = {}  # node -> wall time of its last frame
        self.rig_status: dict[str, Any] | None = None  # the last Status_Rig (preflight)
        self.safe_stop_step: int | None = None
        self.safe_stop_reason: str | None = None
        self.dut_fault: str | None = None
        self.rig_fault: str | None = None
        self.foreign_bench = False
        #: the bench sent BenchSync Stop: the run is over, and a controller's fault reported
        #: after it (the rig, stopped first, sends no more feedback) judges nobody
        self.stopped = False
        self.events: list[tuple[int, str, str]] = []  # (step, text, level) for the recording
        self._outbox: deque[tuple[int, bytes, int | None]] = deque()
        self._table: dict[str, Callable[[dict[str, Any], float], None]] = {
            "RigFeedback": self._feedback,
            "RigPressures": self._pressures,
            "Status_Rig": self._rig_status,
            "ThrustCmd": self._thrust,
            "ControllerDiag": self._diag,
            "Status_Controller": self._controller_status,
            "Heartbeat_Rig": self._heartbeat_rig,
            "Heartbeat_Controller": self._heartbeat_ctl,
            "Heartbeat_Bench": self._foreign_bench,
            "BenchSync": self._foreign_bench,
        }

    # -- the bench's own frames ----------------------------------------------------------------

    def sent(self, msg: can.Message, sync_step: int | None = None) -> None:
        """Remember an own frame, to match it when the bus gives it back."""
        self._outbox.append((msg.arbitration_id, bytes(msg.data), sync_step))

    def _own(self, msg: can.Message) -> None:
        outbox = self._outbox
        if outbox:  # the usual case: the oldest frame not back yet is this one
            fid, data, sync = outbox[0]
            if fid == msg.arbitration_id and data == msg.data:
                outbox.popleft()
                if sync is not None:
                    self.sync_sent.setdefault(sync, 1.0)
                return
        key = (msg.arbitration_id, bytes(msg.data))
        for i, (fid, data, _) in enumerate(self._outbox):
            if (fid, data) == key:
                for _ in range(i):  # everything sent before it and not back: lost
                    _, _, lost_sync = self._outbox.popleft()
                    if lost_sync is not None:
                        self.sync_sent.setdefault(lost_sync, 0.0)
                _, _, sync = self._outbox.popleft()
                if sync is not None:
                    self.sync_sent.setdefault(sync, 1.0)
                return
        # not found: a duplicate or a corrupted copy of an own frame; proves nothing

    # -- frames of the others ------------------------------------------------------------------

    def frame(self, msg: can.Message, decoded: codec.Decoded | None, now_s: float) -> None:
        if getattr(msg, "is_rx", True) is False:
            self._own(msg)
            return
        if decoded is None:
            return
        name = decoded.name
        sender = _sender(name)
        self.heard_at[sender] = now_s
        sig = decoded.signals
        if (
            name not in _OWN_STEP
            and "Step" in sig
            and codec.nearest_step(int(sig["Step"]), self.step) > self.step
        ):
            return  # an answer to a step not run yet: garbage that passed the CRC by chance
        handler = self._table.get(name)
        if handler is not None:
            handler(sig, now_s)

    def _k(self, step16: int) -> int:
        return codec.nearest_step(int(step16), self.step)

    def _feedback(self, sig: dict[str, Any], now_s: float) -> None:
        k = self._k(sig["Step"])
        d = self.data
        d.position_mm[k] = float(sig["EncoderPosition"])
        d.thrust_active[k] = int(sig["ThrustActive"])
        d.end_stop[k] = float(bool(int(sig["EndStopRetracted"]) or int(sig["EndStopExtended"])))
        self.feedback_at.setdefault(k, now_s)
        self.last_feedback_step = max(self.last_feedback_step, k)
        if sig["RigState"] == "SafeStop" and self.safe_stop_step is None:
            self.safe_stop_step = k
            self.events.append((k, f"rig entered safe-stop at step {k}", "WARN"))

    def _pressures(self, sig: dict[str, Any], now_s: float) -> None:
        k = self._k(sig["Step"])
        self.data.gauge_thrust_MPa[k] = float(sig["ThrustPressure"])
        self.rig_done = max(self.rig_done, k)

    def _rig_status(self, sig: dict[str, Any], now_s: float) -> None:
        self.rig_status = dict(sig)
        if int(sig["Answered"]) == 1:
            self.rig_done = max(self.rig_done, min(self._k(sig["Step"]), self.step))

    def _thrust(self, sig: dict[str, Any], now_s: float) -> None:
        k = self._k(sig["Step"])
        if k in self.data.command:
            return
        enable = int(sig["ThrustEnable"])
        self.data.command[k] = (enable, float(sig["ThrustPressure"]), int(sig["GroupMask"]))
        self.thrust_at[k] = now_s
        self.last_thrust_step = max(self.last_thrust_step, k)
        if not enable or not self.diag_due(k):  # no diagnostics follow this command
            self.controller_done = max(self.controller_done, k)

    def _diag(self, sig: dict[str, Any], now_s: float) -> None:
        k = codec.nearest_step(int(sig["DiagStep"]), self.step, 16)
        mux = sig["DiagMux"]
        if mux == "Trajectory":
            self.data.dut_desired_mm[k] = float(sig["DesiredPosition"])
        elif mux == "State":
            sat = sig["ThrustSaturation"]
            self.data.dut_saturation[k] = float(
                _SATURATION.get(str(sat), sat if isinstance(sat, int | float) else 0)
            )
            self.controller_done = max(self.controller_done, min(k, self.step))

    def _controller_status(self, sig: dict[str, Any], now_s: float) -> None:
        if int(sig["Answered"]) == 1:
            self.controller_done = max(self.controller_done, min(self._k(sig["Step"]), self.step))

    def _heartbeat_rig(self, sig: dict[str, Any], now_s: float) -> None:
        self.peers["rig"] = str(sig["NodeState"])
        self.peer_reason["rig"] = str(sig["Reason"])
        if (
            self.safe_stop_step is not None
            and self.safe_stop_reason is None
            and sig["NodeState"] == "SafeStop"
        ):
            self.safe_stop_reason = str(sig["Reason"])
        if sig["NodeState"] == "Fault" and self.rig_fault is None:
            self.rig_fault = f"the rig reports Fault ({sig['Reason']}) at step {self.step}"

    def _heartbeat_ctl(self, sig: dict[str, Any], now_s: float) -> None:
        self.peers["controller"] = str(sig["NodeState"])
        self.peer_reason["controller"] = str(sig["Reason"])
        if sig["NodeState"] == "Fault" and self.dut_fault is None and not self.stopped:
            self.dut_fault = f"the controller latched Fault ({sig['Reason']}) at step {self.step}"
            self.events.append((self.step, self.dut_fault, "ERROR"))

    def _foreign_bench(self, sig: dict[str, Any], now_s: float) -> None:
        self.foreign_bench = True  # not an own frame: another bench sends on this channel

    def diag_due(self, k: int) -> bool:
        """The controller sends its diagnostics of step ``k`` (when it commands)."""
        return k % self.diag_every == 0

    # -- questions of the loop -----------------------------------------------------------------

    def sync_fate(self, k: int) -> bool | None:
        """True: BenchSync(k) went out; False: proven lost; None: not known yet."""
        fate = self.sync_sent.get(k)
        return None if fate is None else fate == 1.0

    def step_over(self, k: int) -> bool:
        """Lockstep: every answer to step ``k`` arrived or is proven lost (or cannot come)."""
        fate = self.sync_fate(k)
        if fate is None:
            return False
        if fate is False:
            return True  # nobody got the sync: nobody answers
        rig = self.rig_done >= k or self.rig_gone
        controller = self.controller_done >= k or self.controller_gone or self.rig_gone
        return rig and controller

    def waiting_for(self, k: int) -> list[str]:
        """Who has not finished step ``k`` yet (for the liveness message)."""
        who = []
        if self.sync_fate(k) is None:
            who.append("the bus (BenchSync echo)")
        if not (self.rig_done >= k or self.rig_gone):
            who.append("rig")
        if not (self.controller_done >= k or self.controller_gone or self.rig_gone):
            who.append("controller")
        return who

    def position_for_load(self, k: int) -> float | None:
        """The encoder position of the latest feedback of a step before ``k`` (a known step)."""
        for j in range(k - 1, -1, -1):
            if j in self.data.position_mm:
                return self.data.position_mm[j]
            if k - j > 64:  # far enough back: use the newest older one
                older = [s for s in self.data.position_mm if s < j]
                return self.data.position_mm[max(older)] if older else None
        return None
