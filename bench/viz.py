"""The rerun recording of a run: entity paths from DBC names, batched columns, the blueprint.

This is the only module that imports rerun. Every decoded signal goes to
``/<sender node>/<Message>/<Signal>`` (``/rig/RigFeedback/EncoderPosition``); the bench's own
derived series go to ``/bench/derived/<name>``. Rows are buffered and sent with
``send_columns`` every ``flush_every`` steps (one ``rr.log`` call costs ~40 us; a column batch is
two orders of magnitude cheaper per row), and the stream is flushed to disk at each batch so that a
crash loses at most one batch.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

APPLICATION_ID = "shield_hil_bench"
STEP_TIMELINE = "step"
TIME_TIMELINE = "time"


def entity(sender: str, message: str, signal: str) -> str:
    """Entity path of one DBC signal."""
    return f"/{sender.lower()}/{message}/{signal}"


def derived(name: str) -> str:
    """Entity path of a series the bench computes itself."""
    return f"/bench/derived/{name}"


def generate_blueprint() -> rrb.Blueprint:
    """The layout a control engineer opens first: tracking, forces, pressures, friction, timing."""

    def view(name: str, *paths: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/", contents=list(paths))

    return rrb.Blueprint(
        rrb.Grid(
            view("Displacement vs desired (mm)", entity("rig", "RigFeedback", "EncoderPosition"),
                 entity("controller", "ControllerDiag", "DesiredPosition"),
                 derived("reference_mm")),
            view("Tracking error e = x - x_d (mm)", derived("error_mm"),
                 entity("controller", "ControllerDiag", "PositionError")),
            view("Thrust force (kN)", entity("controller", "ControllerDiag", "ThrustForce"),
                 entity("rig", "RigTruth", "ThrustForce")),
            view("Pressures (MPa)", entity("rig", "RigPressures", "ThrustPressure"),
                 entity("rig", "RigPressures", "LoadPressure"),
                 entity("controller", "ThrustCmd", "ThrustPressure")),
            view("Friction: estimate vs truth (kN)",
                 entity("controller", "ControllerDiag", "FrictionEstimate"),
                 entity("rig", "RigTruth", "FrictionForce")),
            view("Load: estimate vs truth (kN)",
                 entity("controller", "ControllerDiag", "LoadEstimate"),
                 entity("rig", "RigTruth", "LoadForce"), entity("bench", "LoadCmd", "LoadForce")),
            view("Bristle state: estimate vs truth (um)",
                 entity("controller", "ControllerDiag", "BristleEstimate"),
                 entity("rig", "RigTruth", "BristleDeflection")),
            view("Speed (mm/s)", entity("rig", "RigTruth", "TrueVelocity"),
                 entity("controller", "ControllerDiag", "VelocityEstimate"),
                 entity("controller", "ControllerDiag", "DesiredSpeed")),
            view("Latency and jitter (ms)", derived("command_latency_ms"),
                 derived("sync_jitter_ms")),
            grid_columns=3,
        ),
        rrb.TimePanel(timeline=TIME_TIMELINE),
        collapse_panels=True,
    )


class RerunRecording:
    """Buffers scalar rows and writes them to ``path`` as one rerun recording.

    :param path: the ``.rrd`` file.
    :param recording_id: shared by every writer of the same run.
    :param flush_every: steps between column batches.
    """

    def __init__(self, path: Path, *, recording_id: str, run_name: str,
                 flush_every: int = 100) -> None:
        self.path = Path(path)
        self.flush_every = flush_every
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        self._rec.save(str(self.path), default_blueprint=generate_blueprint())
        self._rec.send_recording_name(run_name)
        self._rows: dict[str, tuple[list[int], list[float], list[float]]] = defaultdict(
            lambda: ([], [], [])
        )
        self._last_flush_step = 0
        self._closed = False

    def scalar(self, path: str, step: int, t_s: float, value: float) -> None:
        steps, times, values = self._rows[path]
        steps.append(step)
        times.append(t_s)
        values.append(float(value))

    def event(self, path: str, step: int, t_s: float, text: str, level: str = "WARN") -> None:
        """A text event (fault injected, process died, safe-stop) at ``step``."""
        self._rec.set_time(STEP_TIMELINE, sequence=step)
        self._rec.set_time(TIME_TIMELINE, duration=t_s)
        self._rec.log(path, rr.TextLog(text, level=level))

    def step_done(self, step: int) -> None:
        if step - self._last_flush_step >= self.flush_every:
            self.flush()
            self._last_flush_step = step

    def flush(self) -> None:
        for path, (steps, times, values) in self._rows.items():
            if not steps:
                continue
            self._rec.send_columns(
                path,
                indexes=[rr.TimeColumn(STEP_TIMELINE, sequence=np.asarray(steps)),
                         rr.TimeColumn(TIME_TIMELINE, duration=np.asarray(times))],
                columns=rr.Scalars.columns(scalars=np.asarray(values)),
            )
            steps.clear()
            times.clear()
            values.clear()
        self._rec.flush()

    def close(self) -> None:
        """Send what is buffered and finish the file (writes the footer)."""
        if self._closed:
            return
        self._closed = True
        self.flush()
        self._rec.disconnect()
