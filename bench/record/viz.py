"""The rerun recording of a run: entity paths from DBC names, batched columns, the blueprint.

This is the only module that imports rerun, and it does so when a recording or a blueprint is
made: a command that stops at bad input, or a run without ``run.rrd``, never loads it. Every
decoded signal goes to ``/<sender node>/<Message>/<Signal>`` (``/rig/RigFeedback/EncoderPosition``);
the bench's own derived series go to ``/bench/derived/<name>``. Rows are buffered and sent with
``send_columns`` every ``flush_every`` steps (one ``rr.log`` call costs ~40 us; a column batch is
two orders of magnitude cheaper per row), and the stream is flushed to disk at each batch so that a
crash loses at most one batch.

The blueprint also shows the run's events (``/bench/events``, a text log), the tolerance bands
(``/bench/tolerance/<band>/<upper|lower>``) and the verdict with its metrics and scenario
(``/bench/summary``, markdown): :meth:`RerunRecording.log_tolerance_bands` and
:meth:`RerunRecording.log_summary` write the last two before the recording is closed.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.scenario.settling import SETTLE_BAND_MM, SETTLE_DWELL_S, SITE_TOLERANCE_MM

if TYPE_CHECKING:
    import rerun.blueprint as rrb
    from rerun.blueprint.api import VisualizerLike
    from rerun.encodings import EntityPathLike

APPLICATION_ID = "shield_hil_bench"
#: how long a flush of the recording may take before the file counts as unwritable (a full disk:
#: rerun's file sink then waits for good, also in its own shutdown at the interpreter's exit)
FLUSH_TIMEOUT_S = 30.0
#: set once a recording could not be flushed: the process must not wait for rerun at its exit
#: (:func:`bench.cli.entry` ends it at once, after its outcome is written)
SINK_STUCK = threading.Event()
STEP_TIMELINE = "step"
TIME_TIMELINE = "time"


def entity(sender: str, message: str, signal: str) -> str:
    """Entity path of one DBC signal."""
    return f"/{sender.lower()}/{message}/{signal}"


def derived(name: str) -> str:
    """Entity path of a series the bench computes itself."""
    return f"/bench/derived/{name}"


EVENTS_ENTITY = "/bench/events"
SUMMARY_ENTITY = "/bench/summary"
TOLERANCE_ROOT = "/bench/tolerance"
# the zoomed error view spans 1.2 times the settle band (|e| < 0.5 mm) either side of zero
ERROR_ZOOM_MM = 1.2 * SETTLE_BAND_MM
# the whole run's error view spans 1.5 times the site tolerance (2 mm) either side of zero: a
# label every millimetre (a view fitted to a 5 mm start error showed the "0" label alone)
ERROR_SITE_MM = 1.5 * SITE_TOLERANCE_MM

Rgb = tuple[int, int, int]
# One colour per role, the same in every view (Okabe-Ito, readable with colour-blindness).
COLOURS: dict[str, Rgb] = {
    "measured": (0, 114, 178),  # blue: what the rig's sensors report
    "measured2": (86, 180, 233),  # sky blue: a second sensor in the same view
    "commanded": (230, 159, 0),  # orange: what the controller (or the bench) asks for
    "truth": (0, 158, 115),  # green: the emulator's hidden truth
    "estimate": (213, 94, 0),  # vermillion: the controller's estimate
    "reference": (204, 121, 167),  # purple: the operator's reference
    "bench": (0, 0, 0),  # black: what the bench computes itself
    "settle_band": (150, 150, 150),  # grey: the settle band
    "final_band": (204, 121, 167),  # purple: the final-error tolerance
}
COMMANDED_WIDTH = 3.0  # drawn wider, so a commanded line stays visible under the measured one


def tolerance(name: str, side: str) -> str:
    """Entity path of one edge (``upper``/``lower``) of a tolerance band (``settle``, ``final``)."""
    return f"{TOLERANCE_ROOT}/{name}/{side}"


TRACKING_TAB = "Tracking error and thrust"
#: ``(view name, legend corner, ((entity path, legend label, colour role), ...), y half-range)``
#: (a fixed y range, ± the half-range in mm; None: fitted to the data)
ViewSpec = tuple[str, str, tuple[tuple[str, str, str], ...], float | None]


def _series_view(
    name: str,
    *series: tuple[str, str, str],
    axis_y: rrb.ScalarAxis | None = None,
    corner: str = "LeftTop",
) -> rrb.TimeSeriesView:
    """A time series view of ``(entity path, legend label, colour role)``, one colour a label;
    its legend in ``corner`` (where the data of that view seldom is)."""
    label_of: dict[Rgb, str] = {}
    role_of: dict[str, str] = {}
    import rerun as rr
    import rerun.blueprint as rrb

    overrides: dict[EntityPathLike, VisualizerLike] = {}
    for path, label, role in series:
        colour = COLOURS[role]
        same_colour_other_label = label_of.setdefault(colour, label) != label
        same_label_other_colour = COLOURS[role_of.setdefault(label, role)] != colour
        if same_colour_other_label or same_label_other_colour:
            raise ValueError(f"view {name!r}: {label!r} does not have a colour of its own")
        width = COMMANDED_WIDTH if role == "commanded" else 1.5
        lines = rr.SeriesLines(colors=[colour], names=[label], widths=[width])
        overrides[path] = lines.visualizer()
    return rrb.TimeSeriesView(
        name=name,
        origin="/",
        contents=[path for path, _, _ in series],
        overrides=overrides,
        axis_y=axis_y,
        plot_legend=rrb.PlotLegend(corner=getattr(rrb.Corner2D, corner), visible=True),
    )


def view_specs() -> tuple[tuple[str, tuple[ViewSpec, ...]], ...]:
    """The plots of the blueprint, by tab: ``((tab name, views), ...)``."""
    rig, ctl, bench = "rig", "controller", "bench"
    bands = (
        (tolerance("settle", "upper"), "settle band", "settle_band"),
        (tolerance("settle", "lower"), "settle band", "settle_band"),
    )
    tracking: tuple[ViewSpec, ...] = (
        (
            "Tracking error, zoomed, with tolerance bands (mm)",
            "RightBottom",
            (
                (derived("error_mm"), "error (bench)", "bench"),
                *bands,
                (tolerance("final", "upper"), "final-error tolerance", "final_band"),
                (tolerance("final", "lower"), "final-error tolerance", "final_band"),
            ),
            ERROR_ZOOM_MM,
        ),
        (
            "Tracking error e = x - r(t), with the site tolerance (mm)",
            "RightBottom",
            (
                (derived("error_mm"), "error (bench)", "bench"),
                (tolerance("site", "upper"), "site tolerance", "final_band"),
                (tolerance("site", "lower"), "site tolerance", "final_band"),
            ),
            ERROR_SITE_MM,
        ),
        (
            "Thrust force (kN)",
            "RightBottom",
            (
                (
                    entity(ctl, "ControllerDiag", "ThrustForce"),
                    "commanded (controller)",
                    "commanded",
                ),
                (entity(rig, "RigTruth", "ThrustForce"), "true (rig)", "truth"),
            ),
            None,
        ),
    )
    plant: tuple[ViewSpec, ...] = (
        (
            "Displacement vs desired (mm)",
            "LeftTop",
            (
                (entity(rig, "RigFeedback", "EncoderPosition"), "encoder position", "measured"),
                (
                    entity(ctl, "ControllerDiag", "DesiredPosition"),
                    "desired (controller)",
                    "commanded",
                ),
                (derived("reference_mm"), "operator reference", "reference"),
            ),
            None,
        ),
        (
            "Pressures: commanded and measured (MPa)",
            "RightBottom",
            (
                (entity(ctl, "ThrustCmd", "ThrustPressure"), "thrust, commanded", "commanded"),
                (entity(rig, "RigPressures", "ThrustPressure"), "thrust, measured", "measured"),
                (entity(rig, "RigPressures", "LoadPressure"), "load, measured", "measured2"),
            ),
            None,
        ),
        (
            "Friction: estimate vs truth (kN)",
            "RightBottom",
            (
                (entity(ctl, "ControllerDiag", "FrictionEstimate"), "estimate", "estimate"),
                (entity(rig, "RigTruth", "FrictionForce"), "true (rig)", "truth"),
            ),
            None,
        ),
        (
            "Load: commanded, estimate, truth (kN)",
            "RightBottom",
            (
                (entity(bench, "LoadCmd", "LoadForce"), "commanded (bench)", "commanded"),
                (entity(ctl, "ControllerDiag", "LoadEstimate"), "estimate", "estimate"),
                (entity(rig, "RigTruth", "LoadForce"), "true (rig)", "truth"),
            ),
            None,
        ),
        (
            "Bristle state: estimate vs truth (µm)",
            "RightBottom",
            (
                (entity(ctl, "ControllerDiag", "BristleEstimate"), "estimate", "estimate"),
                (entity(rig, "RigTruth", "BristleDeflection"), "true (rig)", "truth"),
            ),
            None,
        ),
        (
            "Speed (mm/s)",
            "RightBottom",
            (
                (entity(ctl, "ControllerDiag", "DesiredSpeed"), "desired", "commanded"),
                (entity(ctl, "ControllerDiag", "VelocityEstimate"), "estimate", "estimate"),
                (entity(rig, "RigTruth", "TrueVelocity"), "true (rig)", "truth"),
            ),
            None,
        ),
        (
            "Latency and jitter (ms)",
            "LeftTop",
            (
                (derived("command_latency_ms"), "command latency", "bench"),
                (derived("sync_jitter_ms"), "sync jitter", "reference"),
            ),
            None,
        ),
    )
    return ((TRACKING_TAB, tracking), ("Displacement, pressures, estimates, speed, timing", plant))


def generate_blueprint(present: set[str] | None = None) -> rrb.Blueprint:
    """The layout a control engineer opens first.

    Top: the verdict with its metrics and scenario (markdown, ``/bench/summary``) beside the
    run's events (``/bench/events``: the story of :mod:`bench.record.story` and what the run
    logged). Below, two tabs of plots (tall enough for several ticks): first the error zoomed
    onto the settle band across the top, the whole run's error against the site tolerance and the
    thrust below it; then displacement, pressures, friction, load, bristle state, speed and
    timing. Every series
    in a view has its own colour and legend label.

    :param present: the entity paths that hold data; a view with none of them is left out (the
        latency view of a lockstep run). None: every view (the layout before the run).
    """
    import rerun.blueprint as rrb

    tabs: list[rrb.Container] = []
    for tab, specs in view_specs():
        views = [
            _series_view(
                name,
                *series,
                axis_y=None
                if half is None
                else rrb.ScalarAxis(range=(-half, half), zoom_lock=False),
                corner=corner,
            )
            for name, corner, series, half in specs
            if present is None
            or any(p in present for p, _, _ in series if not p.startswith(TOLERANCE_ROOT))
        ]
        if not views:
            continue
        if tab == TRACKING_TAB and len(views) == 3:
            # the zoomed error across the top, tall enough for a tick every 0.1 mm; below it the
            # whole run's error against the site tolerance beside the thrust
            zoomed, *rest = views
            tabs.append(rrb.Vertical(zoomed, rrb.Horizontal(*rest), row_shares=[3, 2], name=tab))
        else:
            tabs.append(rrb.Grid(*views, grid_columns=2, name=tab))
    header = rrb.Horizontal(
        rrb.TextDocumentView(name="Verdict", origin=SUMMARY_ENTITY),
        rrb.TextLogView(name="Events", origin=EVENTS_ENTITY),
        column_shares=[2, 3],
    )
    return rrb.Blueprint(
        rrb.Vertical(header, rrb.Tabs(*tabs), row_shares=[1, 3]),
        rrb.TimePanel(timeline=TIME_TIMELINE),
        collapse_panels=True,
    )


def _number(value: object) -> str:
    if isinstance(value, bool) or value is None:
        return "—" if value is None else str(value).lower()
    if isinstance(value, int | float):
        return f"{value:.4g}"
    return str(value)


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """The verdict panel's text: outcome and reasons, scenario, metrics, provenance.

    Reads a ``summary.json`` dictionary defensively: ``outcome``/``reasons`` or the older
    ``verdict``/``failures``; missing keys are left out.
    """
    outcome = summary.get("outcome", summary.get("verdict", "unknown"))
    reasons = summary.get("reasons", summary.get("failures")) or []
    lines = [
        f"# {str(outcome).upper()}",
        "",
        f"**{summary.get('scenario', '?')}** with **{summary.get('controller', '?')}**",
        "",
    ]
    lines += [f"- {reason}" for reason in reasons] or ["- every judged metric within its limit"]
    if summary.get("description"):
        lines += ["", str(summary["description"])]
    run = [
        (key, summary[key])
        for key in ("rig", "bus", "mode", "seed", "period_s", "duration_s", "steps")
        if key in summary
    ]
    if run:
        lines += ["", "| run | |", "|---|---|"]
        lines += [f"| {key} | {_number(value)} |" for key, value in run]
    metrics = summary.get("metrics")
    if isinstance(metrics, Mapping) and metrics:
        lines += ["", "| metric | value |", "|---|---|"]
        lines += [f"| {key} | {_number(value)} |" for key, value in metrics.items()]
    provenance = [
        (key, summary[key]) for key in ("started_at", "version", "git_commit") if summary.get(key)
    ]
    if provenance:
        lines += [""] + [f"{key}: `{value}`" for key, value in provenance]
    return "\n".join(lines) + "\n"


class RerunRecording:
    """Buffers scalar rows and writes them to ``path`` as one rerun recording.

    The recording opens in a thread of its own (rerun's import and the file's start take about
    0.4 s), so that a run can go on meanwhile: a wall-clock bench listens for another bench on the
    channel and starts its nodes. The first call that sends something waits for it and raises
    what opening raised (e.g. rerun's ``RuntimeError`` for a file it cannot create); rows and
    tolerance bands are buffered until a flush.

    :param path: the ``.rrd`` file.
    :param recording_id: shared by every writer of the same run.
    :param flush_every: steps between column batches.
    """

    def __init__(
        self, path: Path, *, recording_id: str, run_name: str, flush_every: int = 100
    ) -> None:
        self.path = Path(path)
        self.flush_every = flush_every
        self._rows: dict[str, tuple[list[int], list[float], list[float]]] = defaultdict(
            lambda: ([], [], [])
        )
        self._last_flush_step = 0
        self._closed = False
        self.present: set[str] = set()  # entity paths that got a finite value
        self._summarised = False
        self._stream: tuple[Any, Any] | None = None  # (the rerun module, the recording stream)
        self._open_error: BaseException | None = None
        self._opener = threading.Thread(
            target=self._open, args=(recording_id, run_name), name="rerun-open"
        )
        self._opener.start()

    def _open(self, recording_id: str, run_name: str) -> None:
        from protocol.realtime import lower_this_thread

        lower_this_thread()  # rerun's threads (and its file writes) start from this one
        try:
            import rerun as rr

            rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
            rec.save(str(self.path), default_blueprint=generate_blueprint())
            rec.send_recording_name(run_name)
            self._stream = rr, rec
        except BaseException as err:  # raised again by the first call that needs the stream
            self._open_error = err

    def wait_open(self) -> None:
        """Until the recording is open; raises what opening it raised."""
        self._opened()

    def _opened(self) -> tuple[Any, Any]:
        """(rerun, the recording stream), once the opening thread is done."""
        if self._stream is None:
            self._opener.join(FLUSH_TIMEOUT_S)
            if self._opener.is_alive():  # rerun's file sink waits for good (a full disk)
                SINK_STUCK.set()
                raise OSError(
                    f"the rerun recording {self.path} did not open within {FLUSH_TIMEOUT_S:g} s"
                )
            if self._open_error is not None:
                raise self._open_error
            assert self._stream is not None
        return self._stream

    @property
    def _rr(self) -> Any:
        return self._opened()[0]

    @property
    def _rec(self) -> Any:
        return self._opened()[1]

    def scalar(self, path: str, step: int, t_s: float, value: float) -> None:
        steps, times, values = self._rows[path]
        steps.append(step)
        times.append(t_s)
        values.append(float(value))

    def columns(
        self, path: str, steps: np.ndarray, times_s: np.ndarray, values: np.ndarray
    ) -> None:
        """Rows already batched: one ``send_columns`` for the whole column (every scalar the
        recording writes goes through here)."""
        if path not in self.present and np.isfinite(values).any():
            self.present.add(path)
        self._rec.send_columns(
            path,
            indexes=[
                self._rr.TimeColumn(STEP_TIMELINE, sequence=steps),
                self._rr.TimeColumn(TIME_TIMELINE, duration=times_s),
            ],
            columns=self._rr.Scalars.columns(scalars=values),
        )

    def event(self, path: str, step: int, t_s: float, text: str, level: str = "WARN") -> None:
        """A text event (fault injected, process died, safe-stop) at ``step``."""
        self._rec.set_time(STEP_TIMELINE, sequence=step)
        self._rec.set_time(TIME_TIMELINE, duration=t_s)
        self._rec.log(path, self._rr.TextLog(text, level=level))

    def log_summary(self, summary: Mapping[str, Any]) -> None:
        """The end of the run: the verdict panel (``summary`` as in ``summary.json``, markdown,
        static) and the run's story in the events panel (:func:`bench.record.story.run_story`
        of the ``series.npz`` and ``scenario.toml`` beside the recording). :meth:`close` then
        sends the blueprint again without the views that got no data."""
        text = summary_markdown(summary)
        rr = self._rr
        self._rec.log(
            SUMMARY_ENTITY, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True
        )
        for ev in self.story(summary):
            self.event(
                EVENTS_ENTITY, round(ev.t_s / self._period_s(summary)), ev.t_s, ev.text, ev.level
            )
        self._summarised = True

    @staticmethod
    def _period_s(summary: Mapping[str, Any]) -> float:
        period = summary.get("period_s")
        return float(period) if isinstance(period, int | float) and period > 0 else 1.0

    def story(self, summary: Mapping[str, Any]) -> list[Any]:
        """The events of the run from the files beside the recording (none if unreadable)."""
        from bench.record.story import run_story

        folder = self.path.parent
        try:
            with np.load(folder / "series.npz") as data:
                series = {k: data[k] for k in data.files}
        except (OSError, ValueError):
            series = {}
        faults: Mapping[str, Any] = {}
        dwell_s = SETTLE_DWELL_S
        try:
            from bench.record.export import run_scenario_of

            scenario = run_scenario_of(folder)
            faults, dwell_s = scenario.faults, scenario.expect.settle_dwell_s
        except Exception:  # a summary of a run refused early: no scenario.toml
            pass
        if not series:
            return []
        return run_story(series, summary, faults, dwell_s)

    def log_tolerance_bands(
        self, bands_mm: Mapping[str, float | None], last_step: int, period_s: float
    ) -> None:
        """Each band ``name -> half-width (mm)`` as two flat lines over steps 0..last_step.

        ``settle`` and ``final`` are the bands the zoomed error view shows; ``None`` skips one.
        """
        steps = [0, max(last_step, 0)]
        for name, half_width in bands_mm.items():
            if half_width is None:
                continue
            for side, sign in (("upper", 1.0), ("lower", -1.0)):
                rows = self._rows[tolerance(name, side)]  # sent with the next flush
                rows[0].extend(steps)
                rows[1].extend(k * period_s for k in steps)
                rows[2].extend((sign * half_width, sign * half_width))

    def step_done(self, step: int) -> None:
        if step - self._last_flush_step >= self.flush_every:
            self.flush()
            self._last_flush_step = step

    def flush(self) -> None:
        for path, (steps, times, values) in self._rows.items():
            if not steps:
                continue
            self.columns(path, np.asarray(steps), np.asarray(times), np.asarray(values))
            steps.clear()
            times.clear()
            values.clear()
        self._flush_sink()

    def _flush_sink(self) -> None:
        """Everything sent written to the file, or :class:`OSError` (within the time limit)."""
        if SINK_STUCK.is_set():
            raise OSError(f"the rerun recording {self.path} cannot be written")
        try:
            self._rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as err:  # rerun's "Flush timed out": its file sink failed
            SINK_STUCK.set()
            raise OSError(f"the rerun recording {self.path} cannot be written: {err}") from err

    def close(self) -> None:
        """Send what is buffered (after :meth:`log_summary`: the blueprint again, with only
        the views that got data) and finish the file (writes the footer)."""
        if self._closed:
            return
        self._closed = True
        self.flush()
        if self._summarised:  # the run's end: the layout without the views that got no data
            self._rec.send_blueprint(generate_blueprint(self.present))
            self._flush_sink()
        self._rec.disconnect()
