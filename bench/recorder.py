"""What the bench keeps of a run: the raw CAN log, the per-step series, the rerun recording.

Every frame the bench sends or receives passes through :meth:`Recorder.frame`: it is written to
the CAN log (python-can's candump ``.log`` writer, flushed every ``flush_interval_s`` so that a
crash of any process loses at most that much), decoded with the project's DBC, assigned to the
step it belongs to, kept for the metrics and sent to the rerun recording.

Step of a frame: frames that carry ``Step`` say it; a controller's diagnostics and heartbeat belong
to its last ``ThrustCmd``, the rig's truth and heartbeat to its last ``RigFeedback``, the bench's own
frames to the step being run.
"""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import can
import numpy as np

from bench.viz import RerunRecording, derived, entity
from protocol import codec

STEP_BY_SENDER_MESSAGE = {"Rig": "RigFeedback", "Controller": "ThrustCmd"}
# what the metrics and the summary need per step; everything else goes to rerun only, so that the
# bench's memory does not grow with every signal of a long (soak) run
KEPT_SERIES = frozenset({
    "RigFeedback.EncoderPosition", "ControllerDiag.DesiredPosition",
    "ControllerDiag.ThrustForce", "ControllerDiag.ThrustSaturation",
})
LAST_VALUE_MESSAGES = ("Heartbeat_Rig", "Heartbeat_Controller", "Heartbeat_Bench")




class CanLog:
    """The raw CAN log of the whole bus, readable by ``can.LogReader`` at any moment."""

    def __init__(self, path: Path, *, flush_interval_s: float = 0.1) -> None:
        self.path = Path(path)
        self._writer = can.Logger(str(self.path))
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.count = 0
        self._closed = False

    def write(self, msg: can.Message) -> None:
        self._writer.on_message_received(msg)
        self.count += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self.flush()
            self._last_flush = now

    def flush(self) -> None:
        file = getattr(self._writer, "file", None)
        if file is not None:
            file.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.stop()


class Recorder:
    """Records one run. ``rrd_path=None`` records no rerun file (the benchmark's baseline)."""

    def __init__(self, folder: Path, *, run_name: str, recording_id: str, period_s: float,
                 rrd: bool = True, db: codec.ProtocolDatabase | None = None) -> None:
        self.folder = Path(folder)
        self.db = db or codec.load()
        self.period_s = period_s
        self.can_log = CanLog(self.folder / "can.log")
        self.rerun = (
            RerunRecording(self.folder / "run.rrd", recording_id=recording_id, run_name=run_name)
            if rrd else None
        )
        self.receiver = codec.Receiver(self.db, max_counter_jump=codec.COUNTER_MODULO - 2)
        self.series: dict[str, dict[int, float]] = defaultdict(dict)
        self.last: dict[str, float] = {}  # last value of the heartbeats' counters
        self._sender_step: dict[str, int] = {}
        self.current_step = 0
        self.frames_by_message: dict[str, int] = defaultdict(int)

    # -- frames -------------------------------------------------------------------------------

    def frame(self, msg: can.Message) -> codec.Decoded | None:
        """Log, decode and keep one frame of the bus; returns it decoded (``None`` if dropped)."""
        self.can_log.write(msg)
        decoded = self.receiver.accept(msg)
        if decoded is None:
            return None
        self.frames_by_message[decoded.name] += 1
        info = self.db.info[decoded.name]
        sender = info.senders[0] if info.senders else "Bench"
        if "Step" in decoded.signals and decoded.name != "BenchSync":
            step = codec.nearest_step(int(decoded.signals["Step"]), self.current_step)
            if step > self.current_step:
                return decoded  # logged, but an answer to a step not run yet is not kept
            if STEP_BY_SENDER_MESSAGE.get(sender) == decoded.name:
                self._sender_step[sender] = step
        elif decoded.name == "BenchSync":
            step = int(decoded.signals["Step"])
        elif sender == "Bench":
            step = self.current_step
        elif "DiagStep" in decoded.signals:  # the step modulo 16, nearest the bench's step
            step = codec.nearest_step(int(decoded.signals["DiagStep"]), self.current_step, 16)
        else:
            step = self._sender_step.get(sender, self.current_step)
        self._keep(sender, decoded, step)
        return decoded

    def _keep(self, sender: str, decoded: codec.Decoded, step: int) -> None:
        t_s = step * self.period_s
        for name, value in decoded.signals.items():
            if name in (codec.CRC_SIGNAL, codec.COUNTER_SIGNAL, "Step", "DiagStep"):
                continue
            if isinstance(value, str):
                signal = self.db.message(decoded.name).get_signal_by_name(name)
                if signal.is_multiplexer:
                    continue
                value = next(k for k, v in signal.choices.items() if str(v) == value)
            key = f"{decoded.name}.{name}"
            if key in KEPT_SERIES:
                self.series[key][step] = float(value)
            elif decoded.name in LAST_VALUE_MESSAGES:
                self.last[key] = float(value)
            if self.rerun is not None:
                self.rerun.scalar(entity(sender, decoded.name, name), step, t_s, float(value))

    def derived(self, name: str, step: int, value: float) -> None:
        """A series the bench computes itself (error, reference, latency)."""
        self.series[f"derived.{name}"][step] = value
        if self.rerun is not None:
            self.rerun.scalar(derived(name), step, step * self.period_s, value)

    def event(self, step: int, text: str, level: str = "WARN") -> None:
        if self.rerun is not None:
            self.rerun.event("/bench/events", step, step * self.period_s, text, level)

    def step_done(self, step: int) -> None:
        if self.rerun is not None:
            self.rerun.step_done(step)

    # -- results ------------------------------------------------------------------------------

    def array(self, key: str, steps: int) -> np.ndarray:
        """Series ``key`` ("Message.Signal" or "derived.name") at steps 0..steps, NaN where absent."""
        out = np.full(steps + 1, np.nan)
        for step, value in self.series.get(key, {}).items():
            if 0 <= step <= steps:
                out[step] = value
        return out

    def close(self) -> None:
        self.can_log.close()
        if self.rerun is not None:
            self.rerun.close()
