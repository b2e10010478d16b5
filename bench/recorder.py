"""What the bench keeps of a run: the raw CAN log, the per-step series, the rerun recording.

Every frame the bench sends or receives passes through :meth:`Recorder.frame`: it is written to
the CAN log (python-can's candump ``.log`` writer, flushed every ``flush_interval_s`` so that a
crash of any process loses at most that much), decoded with the project's DBC, assigned to the
step it belongs to, kept for the metrics and buffered for the rerun recording.

Step of a frame: frames that carry ``Step`` say it; a controller's diagnostics and heartbeat
belong to its last ``ThrustCmd``, the rig's truth and heartbeat to its last ``RigFeedback``, the
bench's own frames to the step being run.

Time stamps of the CAN log. With ``simulated_time=True`` (the bench sets it in lockstep) every
frame is stamped with the simulated time of the step being run, t = k·T (k the bench's step, T the
period), instead of the wall clock, so that ``cantools plot``, ``python -m can.logconvert`` and
other log tools show a lockstep run on its own time axis (a 60 s run spans 60 s however fast it
ran). In realtime the frames keep their wall-clock receive times. The log's channel is always
``can0`` (:data:`LOG_CHANNEL`), a name that log formats with numbered channels keep: converted to
``.asc`` it becomes channel 1 and reads back as channel 0, i.e. ``can0`` again. The bus the run
used (zenoh key, virtual channel) is ``summary.json``'s ``bus``.

Rerun data is batched by columns: a frame adds one row (step, time, its signals' values) to the
buffer of its message (and multiplexer group); every ``flush_every`` steps of the recording (100
in realtime, 1000 in lockstep) each buffered signal is sent as one column (``rr.send_columns``),
not one ``rr.log`` per scalar. Entity paths are those of :func:`bench.viz.entity`.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from bench.viz import RerunRecording, derived, entity
from protocol import codec

STEP_BY_SENDER_MESSAGE = {"Rig": "RigFeedback", "Controller": "ThrustCmd"}
# what the metrics and the summary need per step; everything else goes to rerun only, so that the
# bench's memory does not grow with every signal of a long (soak) run
KEPT_SERIES = frozenset(
    {
        "RigFeedback.EncoderPosition",
        "ControllerDiag.DesiredPosition",
        "ControllerDiag.ThrustForce",
        "ControllerDiag.ThrustSaturation",
    }
)
LAST_VALUE_MESSAGES = ("Heartbeat_Rig", "Heartbeat_Controller", "Heartbeat_Bench")
NOT_RECORDED = frozenset({codec.CRC_SIGNAL, codec.COUNTER_SIGNAL, "Step", "DiagStep"})
LOG_CHANNEL = "can0"
# steps between column batches: one ``send_columns`` costs ~0.5 ms whatever its length, so a
# lockstep run (hundreds of steps a second) batches more; a crash loses at most one batch
REALTIME_FLUSH_EVERY = 100
LOCKSTEP_FLUSH_EVERY = 1000


class CanLog:
    """The raw CAN log of the whole bus, readable by ``can.LogReader`` at any moment.

    :param channel: written as every frame's channel (see the module's docstring).
    """

    def __init__(
        self, path: Path, *, flush_interval_s: float = 0.1, channel: str = LOG_CHANNEL
    ) -> None:
        self.path = Path(path)
        self._writer = can.CanutilsLogWriter(self.path, channel=channel)
        self._write = self._writer.on_message_received
        self._file = self._writer.file
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.channel = channel
        self.count = 0
        self._closed = False

    def write(self, msg: can.Message, timestamp_s: float | None = None) -> None:
        """Log ``msg`` (stamped ``timestamp_s`` if given, else its own time) on :attr:`channel`."""
        stamp = msg.timestamp if timestamp_s is None else timestamp_s
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            saved = msg.timestamp, msg.channel
            msg.timestamp, msg.channel = stamp, self.channel
            try:
                self._write(msg)  # python-can's writer knows every other kind of frame
            finally:
                msg.timestamp, msg.channel = saved
        else:  # a classic data frame, as python-can's candump writer formats it
            self._file.write(
                f"({stamp:f}) {self.channel} {msg.arbitration_id:03X}#{msg.data.hex().upper()}"
                f"{' R' if msg.is_rx else ' T'}\n"
            )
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


@dataclass
class _Plan:
    """How the frames of one message (and multiplexer group) are recorded; their buffered rows."""

    columns: list[tuple[str, Callable[[codec.SignalValue], float]]]  # signal, to float
    paths: list[str]  # rerun entity per column
    kept: list[tuple[int, str]]  # column index, series key
    last: list[tuple[int, str]]  # column index, last-value key
    steps: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)


class Recorder:
    """Records one run. ``rrd=False`` records no rerun file (the benchmark's baseline).

    :param simulated_time: stamp the CAN log with t = k·T (lockstep) instead of the wall clock.
    """

    def __init__(
        self,
        folder: Path,
        *,
        run_name: str,
        recording_id: str,
        period_s: float,
        rrd: bool = True,
        db: codec.ProtocolDatabase | None = None,
        simulated_time: bool = False,
    ) -> None:
        self.folder = Path(folder)
        self.db = db or codec.load()
        self.period_s = period_s
        self.simulated_time = simulated_time
        self.can_log = CanLog(self.folder / "can.log")
        self.rerun = (
            RerunRecording(
                self.folder / "run.rrd",
                recording_id=recording_id,
                run_name=run_name,
                flush_every=LOCKSTEP_FLUSH_EVERY if simulated_time else REALTIME_FLUSH_EVERY,
            )
            if rrd
            else None
        )
        self.receiver = codec.Receiver(self.db, max_counter_jump=codec.COUNTER_MODULO - 2)
        self.series: dict[str, dict[int, float]] = defaultdict(dict)
        self.last: dict[str, float] = {}  # last value of the heartbeats' counters
        self._sender_step: dict[str, int] = {}
        self.current_step = 0
        self.frames_by_message: dict[str, int] = defaultdict(int)
        self._plans: dict[tuple[str, tuple[str, ...]], _Plan] = {}
        self._rows_sent_step = 0

    # -- frames -------------------------------------------------------------------------------

    def frame(self, msg: can.Message) -> codec.Decoded | None:
        """Log, decode and keep one frame of the bus; returns it decoded (``None`` if dropped)."""
        if self.simulated_time:
            self.can_log.write(msg, self.current_step * self.period_s)
        else:
            self.can_log.write(msg)
        decoded = self.receiver.accept(msg)
        if decoded is None:
            return None
        self.frames_by_message[decoded.name] += 1
        info = self.db.info[decoded.name]
        sender = info.senders[0] if info.senders else "Bench"
        signals = decoded.signals
        if "Step" in signals and decoded.name != "BenchSync":
            step = codec.nearest_step(int(signals["Step"]), self.current_step)
            if step > self.current_step:
                return decoded  # logged, but an answer to a step not run yet is not kept
            if STEP_BY_SENDER_MESSAGE.get(sender) == decoded.name:
                self._sender_step[sender] = step
        elif decoded.name == "BenchSync":
            step = int(signals["Step"])
        elif sender == "Bench":
            step = self.current_step
        elif "DiagStep" in signals:  # the step modulo 16, nearest the bench's step
            step = codec.nearest_step(int(signals["DiagStep"]), self.current_step, 16)
        else:
            step = self._sender_step.get(sender, self.current_step)
        self._keep(sender, decoded, step)
        return decoded

    def _plan(self, sender: str, decoded: codec.Decoded) -> _Plan:
        key = (decoded.name, tuple(decoded.signals))
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = self._make_plan(sender, decoded.name, key[1])
        return plan

    def _make_plan(self, sender: str, name: str, signals: tuple[str, ...]) -> _Plan:
        message = self.db.message(name)
        columns: list[tuple[str, Callable[[codec.SignalValue], float]]] = []
        for signal_name in signals:
            signal = message.get_signal_by_name(signal_name)
            if signal_name in NOT_RECORDED or signal.is_multiplexer:
                continue
            if signal.choices:
                number = {str(v): float(k) for k, v in signal.choices.items()}
                columns.append((signal_name, number.__getitem__))  # type: ignore[arg-type]
            else:
                columns.append((signal_name, float))
        keys = [f"{name}.{s}" for s, _ in columns]
        return _Plan(
            columns=columns,
            paths=[entity(sender, name, s) for s, _ in columns],
            kept=[(i, k) for i, k in enumerate(keys) if k in KEPT_SERIES],
            last=[(i, k) for i, k in enumerate(keys) if name in LAST_VALUE_MESSAGES],
        )

    def _keep(self, sender: str, decoded: codec.Decoded, step: int) -> None:
        plan = self._plan(sender, decoded)
        signals = decoded.signals
        row = tuple([convert(signals[name]) for name, convert in plan.columns])
        for i, key in plan.kept:
            self.series[key][step] = row[i]
        for i, key in plan.last:
            self.last[key] = row[i]
        if self.rerun is not None and row:
            plan.steps.append(step)
            plan.times.append(step * self.period_s)
            plan.rows.append(row)

    def _send_rows(self) -> None:
        """Every buffered row to the recording, one column per signal."""
        assert self.rerun is not None
        for plan in self._plans.values():
            if not plan.rows:
                continue
            steps = np.asarray(plan.steps, dtype=np.int64)
            times = np.asarray(plan.times, dtype=np.float64)
            values = np.asarray(plan.rows, dtype=np.float64)
            for i, path in enumerate(plan.paths):
                self.rerun.columns(path, steps, times, values[:, i])
            plan.steps.clear()
            plan.times.clear()
            plan.rows.clear()

    def derived(self, name: str, step: int, value: float) -> None:
        """A series the bench computes itself (error, reference, latency)."""
        self.series[f"derived.{name}"][step] = value
        if self.rerun is not None:
            self.rerun.scalar(derived(name), step, step * self.period_s, value)

    def event(self, step: int, text: str, level: str = "WARN") -> None:
        if self.rerun is not None:
            self.rerun.event("/bench/events", step, step * self.period_s, text, level)

    def step_done(self, step: int) -> None:
        """End of step ``step``: every ``flush_every`` steps the buffered rows go to rerun."""
        if self.rerun is not None:
            if step - self._rows_sent_step >= self.rerun.flush_every:
                self._send_rows()  # before the recording's own flush at the same step
                self._rows_sent_step = step
            self.rerun.step_done(step)

    # -- results ------------------------------------------------------------------------------

    def array(self, key: str, steps: int) -> np.ndarray:
        """Series ``key`` ("Message.Signal" or "derived.name") at steps 0..steps; NaN if absent."""
        out = np.full(steps + 1, np.nan)
        for step, value in self.series.get(key, {}).items():
            if 0 <= step <= steps:
                out[step] = value
        return out

    def close(self) -> None:
        self.can_log.close()
        if self.rerun is not None:
            self._send_rows()
            self.rerun.close()
