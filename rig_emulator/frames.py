"""The rig's outgoing frames, built from its state: feedback, gauges, truth, status, heartbeat.

Values are clipped into their DBC ranges (:class:`protocol.node.SignalRanges`) before encoding; the
heartbeat is :class:`protocol.node.HeartbeatCounter`. No I/O here.
"""

from __future__ import annotations

from typing import Any

import can
import numpy as np

from protocol import codec
from protocol.node import HeartbeatCounter, SignalRanges
from rig_emulator import sensors
from rig_emulator.params import RigParams
from rig_emulator.plant import PlantState, friction_force_N, load_force_N, thrust_force_N
from rig_emulator.plant_faults import FaultState

_TRUTH_MUX = ("Motion", "Friction", "Forces")


class RigFrames:
    """Encodes the rig's frames through one :class:`protocol.codec.Transmitter`."""

    def __init__(self, db: codec.ProtocolDatabase) -> None:
        self.tx = codec.Transmitter(db)
        self.heartbeat = HeartbeatCounter(db, "Heartbeat_Rig")
        self.ranges = {m: SignalRanges(db, m) for m in ("RigFeedback", "RigTruth", "Status_Rig")}

    def step(
        self,
        p: RigParams,
        st: PlantState,
        fault_state: FaultState,
        rng: np.random.Generator,
        state: str,
        k: int,
        thrust_active: bool,
    ) -> tuple[list[can.Message], float]:
        """The sensors sampled at step ``k`` (through the injected faults): ``RigFeedback(k)``
        and ``RigPressures(k)``, and the encoder position sent (mm)."""
        seen_x, thrust_bias, load_bias = fault_state.sensor_view(p, st)
        r = sensors.sample(
            p, st, rng=rng, position_m=seen_x, thrust_bias_Pa=thrust_bias, load_bias_Pa=load_bias
        )
        encoder_mm = self.encoder_mm(r, p)
        return self.feedback(state, k, encoder_mm, r, thrust_active), encoder_mm

    def encoder_mm(self, reading: sensors.Readings, params: RigParams) -> float:
        """The encoder position as sent (mm, clipped into the DBC range)."""
        return self.ranges["RigFeedback"].clip(
            "EncoderPosition", reading.encoder_position_m(params) * 1e3
        )

    def feedback(
        self, state: str, k: int, encoder_mm: float, r: sensors.Readings, thrust_active: bool
    ) -> list[can.Message]:
        """``RigFeedback(k)`` then ``RigPressures(k)``."""
        step = codec.step16(k)
        return [
            self.tx.message(
                "RigFeedback",
                {
                    "RigState": state,
                    "Step": step,
                    "EncoderPosition": encoder_mm,
                    "EndStopRetracted": int(r.end_stop_retracted),
                    "EndStopExtended": int(r.end_stop_extended),
                    "ThrustActive": int(thrust_active),
                },
            ),
            self.tx.message(
                "RigPressures",
                {
                    "Step": step,
                    "ThrustPressure": r.thrust_pressure_Pa * 1e-6,
                    "LoadPressure": r.load_pressure_Pa * 1e-6,
                },
            ),
        ]

    def truth(self, p: RigParams, st: PlantState) -> list[can.Message]:
        """The three ``RigTruth`` mux frames: motion, friction, forces."""
        return [
            self._truth(
                0, {"TruePosition": st.position_m * 1e3, "TrueVelocity": st.velocity_m_per_s * 1e3}
            ),
            self._truth(
                1,
                {
                    "FrictionForce": friction_force_N(p, st) * 1e-3,
                    "BristleDeflection": st.bristle_m * 1e6,
                },
            ),
            self._truth(
                2,
                {
                    "LoadForce": load_force_N(p, st) * 1e-3,
                    "ThrustForce": thrust_force_N(p, st) * 1e-3,
                },
            ),
        ]

    def _truth(self, mux: int, values: dict[str, float]) -> can.Message:
        ranges = self.ranges["RigTruth"]
        signals: dict[str, Any] = {"TruthMux": _TRUTH_MUX[mux]}
        for key, value in values.items():
            signals[key] = ranges.clip(key, value)
        return self.tx.message("RigTruth", signals)

    def status(self, state: str, answered_step: int | None, encoder_mm: float) -> can.Message:
        """``Status_Rig``: the last step answered (None: none in this run) and the encoder."""
        return self.tx.message(
            "Status_Rig",
            {
                "RigState": state,
                "Step": codec.step16(answered_step) if answered_step is not None else 0,
                "EncoderPosition": self.ranges["Status_Rig"].clip("EncoderPosition", encoder_mm),
                "Answered": int(answered_step is not None),
            },
        )
