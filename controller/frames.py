"""The controller's outgoing frames: ``ThrustCmd``, ``Status_Controller``, the heartbeat and the
``ControllerDiag`` mux frames (what its law reports at step k).

Six mux frames a step (Trajectory, Errors, Forces, Friction, Parameters, State), each with
``DiagStep`` = k mod 16 so the bench can tell the step even when ``ThrustCmd(k)`` was lost. A value
outside its DBC range (or not finite) is clipped into it (NaN becomes 0) and counted. No I/O here.
"""

from __future__ import annotations

import math
from typing import Any

import can

from controller.loop import StepOutput
from protocol import codec
from protocol.node import HeartbeatCounter, SignalRanges

_MM = 1e-3


class ControllerFrames:
    """Encodes the controller's frames through one :class:`protocol.codec.Transmitter`."""

    def __init__(self, db: codec.ProtocolDatabase) -> None:
        self.tx = codec.Transmitter(db)
        self.heartbeat = HeartbeatCounter(db, "Heartbeat_Controller")
        self.ranges = SignalRanges(db, "ControllerDiag")
        self.thrust_ranges = SignalRanges(db, "ThrustCmd")
        self.clipped = 0  # diagnostic values that did not fit their DBC range

    def thrust(self, k: int, *, enable: bool, pressure_Pa: float, group_mask: int) -> can.Message:
        """``ThrustCmd(k)``: the pressure clipped into its DBC range, 0 when disabled."""
        mpa = self.thrust_ranges.clip("ThrustPressure", pressure_Pa * 1e-6) if enable else 0.0
        return self.tx.message(
            "ThrustCmd",
            {
                "ThrustEnable": int(enable),
                "Step": codec.step16(k),
                "ThrustPressure": mpa,
                "GroupMask": group_mask,
            },
        )

    def status(self, state: str, answered: int | None) -> can.Message:
        """``Status_Controller``: the last step answered in the run (None: none yet)."""
        return self.tx.message(
            "Status_Controller",
            {
                "NodeState": state,
                "Step": codec.step16(answered or 0),
                "Answered": int(answered is not None),
            },
        )

    def _value(self, name: str, value: float) -> float:
        if not self.ranges.inside(name, value):
            self.clipped += 1
            return 0.0 if math.isnan(value) else self.ranges.clip(name, value)
        return value

    def diagnostics(self, out: StepOutput, k: int) -> list[can.Message]:
        """The six mux frames of step ``k``, in mux order (State last: the bench's evidence)."""
        d = out.command.diagnostics
        r = out.reference
        v = self._value
        groups: tuple[tuple[str, dict[str, Any]], ...] = (
            (
                "Trajectory",
                {
                    "DesiredPosition": v("DesiredPosition", r.x_d_m / _MM),
                    "DesiredSpeed": v("DesiredSpeed", r.v_d_m_per_s / _MM),
                },
            ),
            (
                "Errors",
                {
                    "PositionError": v(
                        "PositionError", (out.measurement.position_m - r.x_d_m) / _MM
                    ),
                    "SpeedError": v("SpeedError", d.speed_error_m_per_s / _MM),
                },
            ),
            (
                "Forces",
                {
                    "ThrustForce": v("ThrustForce", out.thrust_N * 1e-3),
                    "LoadEstimate": v("LoadEstimate", d.load_estimate_N * 1e-3),
                },
            ),
            (
                "Friction",
                {
                    "FrictionEstimate": v("FrictionEstimate", d.friction_estimate_N * 1e-3),
                    "BristleEstimate": v("BristleEstimate", d.bristle_estimate_m * 1e6),
                },
            ),
            (
                "Parameters",
                {
                    "J1Estimate": v("J1Estimate", d.j1_estimate_N_per_m * 1e-6),
                    "J2Estimate": v("J2Estimate", d.j2_estimate_N_s_per_m * 1e-6),
                },
            ),
            (
                "State",
                {
                    "VelocityEstimate": v(
                        "VelocityEstimate", out.measurement.velocity_m_per_s / _MM
                    ),
                    "ThrustSaturation": out.saturation,
                    "AdaptationFrozen": int(bool(d.adaptation_frozen)),
                },
            ),
        )
        step4 = k % 16
        return [
            self.tx.message("ControllerDiag", {"DiagMux": mux, "DiagStep": step4, **signals})
            for mux, signals in groups
        ]
