"""What the bench keeps of a run: the raw CAN log, the per-step series, the rerun recording.

Every frame the bench sends or receives passes through :meth:`Recorder.frame`: it is written to
the CAN log (python-can's candump ``.log`` format, byte for byte; the lines are buffered and
written and flushed every ``flush_interval_s`` so that a crash of any process loses at most that
much), decoded with the project's DBC, assigned to the step it belongs to, kept for the metrics
and buffered for the rerun recording.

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
not one ``rr.log`` per scalar. Entity paths are those of :func:`bench.record.viz.entity`.

File I/O and the rerun stream leave the step's path in realtime: a :class:`Writer` runs them in
a thread of its own, at the default scheduling policy (below a bench under ``--rt``), fed through a
bounded queue that the bench never waits on. A full queue drops the item, counts it by kind
(``summary.json`` ``frames.writer``) and the run names it; a write that failed raises at the next
step. In lockstep the writer runs each item at once, in the bench's thread (no wall clock to
keep).

Length: the CAN log and the recorder share one frame's hot path (log, decode, step, rows); split
apart, every frame would pay one more call.
"""

from __future__ import annotations

import functools
import queue
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench.record.columns import StepColumn
from bench.record.viz import RerunRecording, derived, entity
from protocol import codec
from protocol.dbc import nearest_step
from protocol.realtime import lower_this_thread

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
#: items (a CAN log batch, a rerun column, an event) the writer's queue holds at most
WRITER_QUEUE_MAX = 4096


class Writer:
    """Runs the recording's file and stream I/O: at once (``threaded=False``) or in a thread of
    its own at the default policy, through a bounded queue never waited on (:meth:`submit`)."""

    def __init__(self, *, threaded: bool, maxsize: int = WRITER_QUEUE_MAX) -> None:
        self.threaded = threaded
        self.dropped: dict[str, int] = defaultdict(int)  # kind -> items lost to a full queue
        self.done = 0
        self.error: BaseException | None = None  # the first write that failed
        self._queue: queue.Queue[tuple[str, Callable[..., Any], tuple[Any, ...]] | None] = (
            queue.Queue(maxsize)
        )
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._work, name="recorder-writer", daemon=True)
            self._thread.start()

    def submit(self, kind: str, fn: Callable[..., Any], *args: Any, wait: bool = False) -> None:
        """Run ``fn(*args)``: in the writer's thread when threaded. Never blocks unless ``wait``
        (only off the step's path): a full queue drops it and counts it under ``kind``."""
        if not self.threaded:
            fn(*args)
            self.done += 1
            return
        if self._thread is None:  # closed: what comes after close runs here
            fn(*args)
            return
        try:
            self._queue.put((kind, fn, args), block=wait)
        except queue.Full:
            self.dropped[kind] += 1

    def _work(self) -> None:
        lower_this_thread(writer=True)  # made by a real-time thread: its I/O must not compete
        while True:
            item = self._queue.get()
            if item is None:
                return
            _kind, fn, args = item
            try:
                fn(*args)
                self.done += 1
            except BaseException as err:  # raised at the next step (check) or at close
                if self.error is None:
                    self.error = err

    def check(self) -> None:
        """:raises: what a write in the writer's thread raised (e.g. ``OSError``: disk full)."""
        if self.error is not None:
            error, self.error = self.error, None
            raise error

    def close(self) -> None:
        """Every queued item written, the thread ended; raises a write's error."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        self.check()

    def as_dict(self) -> dict[str, Any]:
        return {
            "threaded": self.threaded,
            "written": self.done,
            "dropped": dict(self.dropped),
            "queue_max": self._queue.maxsize,
        }


class CanLog:
    """The raw CAN log of the whole bus, readable by ``can.LogReader`` at any moment.

    :param channel: written as every frame's channel (see the module's docstring).
    """

    def __init__(
        self,
        path: Path,
        *,
        flush_interval_s: float = 0.1,
        channel: str = LOG_CHANNEL,
        writer: Writer | None = None,
    ) -> None:
        self.path = Path(path)
        self.writer = writer or Writer(threaded=False)
        self._writer = can.CanutilsLogWriter(self.path, channel=channel)
        self._write = self._writer.on_message_received
        self._file = self._writer.file
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.channel = channel
        self.count = 0
        self._closed = False
        self._pending: list[str] = []  # formatted lines not written yet (see write)
        self._stamp: float | None = None
        self._prefix = ""  # "(stamp) channel " of self._stamp
        self._heads: dict[int, str] = {}  # frame id -> "ID#"

    def write(self, msg: can.Message, timestamp_s: float | None = None) -> None:
        """Log ``msg`` (stamped ``timestamp_s`` if given, else its own time) on :attr:`channel`.

        Classic data frames are formatted here, exactly as python-can's candump writer does, and
        written with the next :meth:`flush` (every ``flush_interval_s``, and at close): one write
        per batch instead of one per frame; the line's time stamp and id are formatted once for
        every frame that shares them (a lockstep step's frames share its time)."""
        stamp = msg.timestamp if timestamp_s is None else timestamp_s
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            self._hand_over()  # python-can's writer writes to the file at once: keep order
            copy = can.Message(
                timestamp=stamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                is_fd=msg.is_fd,
                is_rx=msg.is_rx,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
                dlc=msg.dlc,
                data=bytes(msg.data),
                channel=self.channel,
            )
            self.writer.submit("can.log", self._write, copy)  # it knows every other kind
        else:  # a classic data frame, as python-can's candump writer formats it
            if stamp != self._stamp or not stamp:  # equal floats print alike, but -0.0 and 0.0
                self._stamp = stamp
                self._prefix = f"({stamp:f}) {self.channel} "
            frame_id = msg.arbitration_id
            head = self._heads.get(frame_id)
            if head is None:
                head = self._heads[frame_id] = f"{frame_id:03X}#"
            self._pending.append(
                f"{self._prefix}{head}{msg.data.hex().upper()}{' R' if msg.is_rx else ' T'}\n"
            )
        self.count += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self.flush()
            self._last_flush = now

    def _hand_over(self) -> None:
        """The pending lines to the writer (one item: the text of the batch)."""
        if self._pending:
            text = "".join(self._pending)
            self._pending.clear()
            self.writer.submit("can.log", self._file.write, text)

    def _flush_file(self) -> None:
        file = getattr(self._writer, "file", None)
        if file is not None:
            file.flush()

    def flush(self) -> None:
        """Every line so far to the file and flushed (by the writer: at once, or queued)."""
        if getattr(self._writer, "file", None) is not None:
            self._hand_over()
            self.writer.submit("can.log", self._flush_file)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._hand_over()
            self.writer.submit("can.log", self._writer.stop, wait=True)


_BY_STEP, _SYNC, _BENCH, _DIAG, _SENDER = range(5)  # how a plan finds a frame's step


@dataclass(slots=True)
class _Plan:
    """How the frames of one message (and multiplexer group) are recorded; their buffered rows
    (raw decoded values: choice names become numbers when a batch is sent)."""

    sender: str
    rule: int  # how the step of a frame is found (see Recorder.frame)
    sets_sender_step: bool  # the sender's step message: its later frames belong to this step
    values: Callable[[dict[str, codec.SignalValue]], tuple[codec.SignalValue, ...]]
    numbers: list[dict[str, float] | None]  # per column: choice name -> number, or None
    paths: list[str]  # rerun entity per column
    kept: list[tuple[int, str, Callable[[codec.SignalValue], float]]]  # column, series, to float
    last: list[tuple[int, str, Callable[[codec.SignalValue], float]]]  # column, key, to float
    steps: list[int] = field(default_factory=list)
    rows: list[tuple[codec.SignalValue, ...]] = field(default_factory=list)


def _getter(names: list[str]) -> Callable[[dict[str, codec.SignalValue]], tuple[Any, ...]]:
    """``signals -> tuple of the values of names`` (one C call)."""
    if len(names) == 1:
        name = names[0]
        return lambda signals: (signals[name],)
    return itemgetter(*names) if names else (lambda signals: ())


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
        steps: int = 0,
    ) -> None:
        self.folder = Path(folder)
        self.db = db or codec.load()
        self.period_s = period_s
        self.simulated_time = simulated_time
        self.writer = Writer(threaded=not simulated_time)  # realtime: off the step's path
        self.can_log = CanLog(self.folder / "can.log", writer=self.writer)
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
        #: "Message.Signal" or "derived.name" -> its values by step, sized for ``steps``
        self.series: dict[str, StepColumn] = defaultdict(functools.partial(StepColumn, steps))
        self.last: dict[str, float] = {}  # last value of the heartbeats' counters
        self._sender_step: dict[str, int] = {}
        self.current_step = 0
        self.frames_by_message: dict[str, int] = defaultdict(int)
        self._plans: dict[str | tuple[str, codec.SignalValue], _Plan] = {}  # name (, mux value)
        self._mux = {n: (lay.mux.name if lay.mux else None) for n, lay in self.db.layouts.items()}
        self._rows_sent_step = 0
        self._rrd = self.rerun is not None
        self._log = self.can_log.write
        self._accept = self.receiver.accept

    # -- frames -------------------------------------------------------------------------------

    def frame(self, msg: can.Message) -> codec.Decoded | None:
        """Log, decode and keep one frame of the bus; returns it decoded (``None`` if dropped).

        Step of a frame (see the module): its ``Step`` (an answer to a step not run yet is
        logged but not kept), ``BenchSync``'s own, the step being run for the bench's frames, the
        ``DiagStep`` nearest the bench's step, else its sender's last step message."""
        if self.simulated_time:
            self._log(msg, self.current_step * self.period_s)
        else:
            self._log(msg)
        decoded = self._accept(msg)
        if decoded is None:
            return None
        name = decoded.name
        signals = decoded.signals
        self.frames_by_message[name] += 1
        mux = self._mux[name]
        key = name if mux is None else (name, signals[mux])
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = self._make_plan(name, tuple(signals))
        rule = plan.rule
        current = self.current_step
        if rule == _BY_STEP:
            step = nearest_step(int(signals["Step"]), current)
            if step > current:
                return decoded  # logged, but an answer to a step not run yet is not kept
            if plan.sets_sender_step:
                self._sender_step[plan.sender] = step
        elif rule == _SYNC:
            step = int(signals["Step"])
        elif rule == _BENCH:
            step = current
        elif rule == _DIAG:  # the step modulo 16, nearest the bench's step
            step = nearest_step(int(signals["DiagStep"]), current, 16)
        else:
            step = self._sender_step.get(plan.sender, current)
        row = plan.values(signals)
        if plan.kept:
            series = self.series
            for i, series_key, to_float in plan.kept:
                series[series_key][step] = to_float(row[i])
        if plan.last:
            last = self.last
            for i, last_key, to_float in plan.last:
                last[last_key] = to_float(row[i])
        if self._rrd and row:
            plan.steps.append(step)
            plan.rows.append(row)
        return decoded

    def _make_plan(self, name: str, signals: tuple[str, ...]) -> _Plan:
        info = self.db.info[name]
        sender = info.senders[0] if info.senders else "Bench"
        if "Step" in signals and name != "BenchSync":
            rule = _BY_STEP
        elif name == "BenchSync":
            rule = _SYNC
        elif sender == "Bench":
            rule = _BENCH
        elif "DiagStep" in signals:
            rule = _DIAG
        else:
            rule = _SENDER
        message = self.db.message(name)
        names: list[str] = []
        numbers: list[dict[str, float] | None] = []
        for signal_name in signals:
            signal = message.get_signal_by_name(signal_name)
            if signal_name in NOT_RECORDED or signal.is_multiplexer:
                continue
            names.append(signal_name)
            numbers.append(
                {str(v): float(k) for k, v in signal.choices.items()} if signal.choices else None
            )
        keys = [f"{name}.{s}" for s in names]
        convert: list[Callable[[codec.SignalValue], float]] = [
            float if n is None else n.__getitem__  # type: ignore[misc]
            for n in numbers
        ]
        return _Plan(
            sender=sender,
            rule=rule,
            sets_sender_step=STEP_BY_SENDER_MESSAGE.get(sender) == name,
            values=_getter(names),
            numbers=numbers,
            paths=[entity(sender, name, s) for s in names],
            kept=[(i, k, convert[i]) for i, k in enumerate(keys) if k in KEPT_SERIES],
            last=[(i, k, convert[i]) for i, k in enumerate(keys) if name in LAST_VALUE_MESSAGES],
        )

    def _send_rows(self) -> None:
        """Every buffered row to the recording, one column per signal."""
        assert self.rerun is not None
        for plan in self._plans.values():
            if not plan.rows:
                continue
            steps = np.asarray(plan.steps, dtype=np.int64)
            times = steps * self.period_s  # k·T, as the frame's own step time
            columns = list(zip(*plan.rows, strict=True))
            for path, numbers, column in zip(plan.paths, plan.numbers, columns, strict=True):
                values = np.array(
                    column if numbers is None else [numbers[v] for v in column],
                    dtype=np.float64,
                )
                self.writer.submit("rerun", self.rerun.columns, path, steps, times, values)
            plan.steps.clear()
            plan.rows.clear()

    def derived(self, name: str, step: int, value: float) -> None:
        """A series the bench computes itself (error, reference, latency)."""
        self.series[f"derived.{name}"][step] = value
        if self.rerun is not None:  # after the steps (the judgement): it may wait
            rerun = self.rerun
            self.writer.submit(
                "rerun", rerun.scalar, derived(name), step, step * self.period_s, value, wait=True
            )

    def event(self, step: int, text: str, level: str = "WARN") -> None:
        if self.rerun is not None:
            self.writer.submit(
                "rerun", self.rerun.event, "/bench/events", step, step * self.period_s, text, level
            )

    def step_done(self, step: int) -> None:
        """End of step ``step``: every ``flush_every`` steps the buffered rows go to rerun.

        :raises: what a write of the writer's thread raised since (e.g. ``OSError``)."""
        self.writer.check()
        if self.rerun is not None:
            if step - self._rows_sent_step >= self.rerun.flush_every:
                self._send_rows()  # before the recording's own flush at the same step
                self._rows_sent_step = step
            self.writer.submit("rerun", self.rerun.step_done, step)

    # -- results ------------------------------------------------------------------------------

    def array(self, key: str, steps: int) -> np.ndarray:
        """Series ``key`` ("Message.Signal" or "derived.name") at steps 0..steps; NaN if absent."""
        column = self.series.get(key)
        return column.array(steps) if column is not None else np.full(steps + 1, np.nan)

    def close(self) -> None:
        self.can_log.close()
        try:
            if self.rerun is not None:
                self._send_rows()
                self.writer.submit("rerun", self.rerun.close, wait=True)
        finally:
            self.writer.close()
