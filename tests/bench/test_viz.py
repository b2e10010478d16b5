"""The viewer's blueprint, read back from the stored recording (`rerun.chunk.RrdReader`).

What a control engineer must find when opening `run.rrd`: every series of a plot in its own
colour, the commanded and the measured thrust pressure side by side, the tracking error zoomed
onto its tolerance bands, the run's events as a text log, the verdict with its metrics and
scenario as markdown.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from rerun.chunk import RrdReader

from bench.record.viz import (
    COLOURS,
    ERROR_ZOOM_MM,
    EVENTS_ENTITY,
    SUMMARY_ENTITY,
    RerunRecording,
    _series_view,
    derived,
    entity,
    summary_markdown,
    tolerance,
)
from tests.support import env

REPO = Path(__file__).resolve().parents[2]
_OVERRIDE = re.compile(r"^/view/([^/]+)/ViewContents/overrides(/.+)/visualizers/[^/]+$")
_VIEW_PART = re.compile(r"^/view/([^/]+)(?:/(ViewContents|ScalarAxis))?$")
COMMANDED_PRESSURE = entity("controller", "ThrustCmd", "ThrustPressure")
MEASURED_PRESSURE = entity("rig", "RigPressures", "ThrustPressure")


@dataclass
class View:
    kind: str = ""
    name: str = ""
    origin: str = ""
    contents: list[str] = field(default_factory=list)
    y_range: tuple[float, float] | None = None
    lines: dict[str, tuple[int, str]] = field(default_factory=dict)  # entity -> (colour, label)


def _rows(chunk: Any) -> dict[str, Any]:
    """The last row of a blueprint chunk: component name -> its instances (a list)."""
    batch = chunk.to_record_batch()
    return {
        f.name: batch.column(i).to_pylist()[-1]
        for i, f in enumerate(batch.schema)
        if ":" in f.name  # component columns; the time and row-id columns are left out
    }


def stored_views(rrd: Path, which: int = -1) -> dict[str, View]:
    """The views of a blueprint stored in ``rrd``, by view id: ``which`` -1 the one the viewer
    opens (the run's end sends the layout again without the views that got no data: the one
    with the fewest views), 0 the layout made before the run."""
    reader = RrdReader(rrd)
    layouts = [_views(reader, store) for store in reader.blueprints()]
    return sorted(layouts, key=len, reverse=True)[which]


def _views(reader: RrdReader, store: Any) -> dict[str, View]:
    views: dict[str, View] = {}
    for chunk in reader.store(store=store).stream().to_chunks():
        path, row = str(chunk.entity_path), _rows(chunk)
        if match := _OVERRIDE.match(path):
            if "SeriesLines:colors" in row:
                view = views.setdefault(match.group(1), View())
                view.lines[match.group(2)] = (
                    row["SeriesLines:colors"][0],
                    row["SeriesLines:names"][0],
                )
        elif match := _VIEW_PART.match(path):
            view = views.setdefault(match.group(1), View())
            if match.group(2) is None:
                view.kind = row["ViewBlueprint:class_identifier"][0]
                view.name = row["ViewBlueprint:display_name"][0]
                view.origin = row["ViewBlueprint:space_origin"][0]
            elif match.group(2) == "ViewContents":
                view.contents = row["ViewContents:query"]
            elif row.get("ScalarAxis:range"):
                low, high = row["ScalarAxis:range"][0]
                view.y_range = (low, high)
    return views


def stored_texts(rrd: Path, path: str, component: str = "text") -> list[str]:
    """Every text logged at ``path`` in the recording (TextLog or TextDocument); ``component``
    ``media_type`` gives a TextDocument's media types instead."""
    texts = []
    for chunk in RrdReader(rrd).store().stream().filter(content=path).to_chunks():
        batch = chunk.to_record_batch()
        for i, f in enumerate(batch.schema):
            if f.name.endswith(f":{component}"):
                texts += batch.column(i).to_pylist()
    return [t[0] if isinstance(t, list) else t for t in texts]


def _rgba(rgb: tuple[int, int, int]) -> int:
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def check_blueprint(views: dict[str, View]) -> None:
    """The assertions every stored blueprint of a run must satisfy."""
    by_kind: dict[str, list[View]] = {}
    for view in views.values():
        by_kind.setdefault(view.kind, []).append(view)
    assert [v.origin for v in by_kind.get("TextDocument", [])] == [SUMMARY_ENTITY]
    assert [v.origin for v in by_kind.get("TextLog", [])] == [EVENTS_ENTITY]

    series = by_kind["TimeSeries"]
    for view in series:
        assert set(view.contents) == set(view.lines), f"{view.name}: a series has no colour"
        label_of: dict[int, str] = {}
        for colour, label in view.lines.values():
            assert label_of.setdefault(colour, label) == label, (
                f"{view.name}: {label!r} and {label_of[colour]!r} share a colour"
            )

    pressures = [v for v in series if {COMMANDED_PRESSURE, MEASURED_PRESSURE} <= set(v.contents)]
    assert len(pressures) == 1, "no view shows commanded and measured thrust pressure together"
    commanded, measured = (
        pressures[0].lines[p][0] for p in (COMMANDED_PRESSURE, MEASURED_PRESSURE)
    )
    assert commanded == _rgba(COLOURS["commanded"]) and measured == _rgba(COLOURS["measured"])

    zoomed = [
        v
        for v in series
        if v.y_range is not None and v.y_range[1] < 1.0 and derived("error_mm") in v.contents
    ]
    assert len(zoomed) == 1, "no zoomed error view"
    low, high = zoomed[0].y_range or (0.0, 0.0)
    assert low == pytest.approx(-ERROR_ZOOM_MM) and high == pytest.approx(ERROR_ZOOM_MM)
    assert high < 1.0, "the zoom must show an error well under a millimetre"
    for band in ("settle", "final"):
        for side in ("upper", "lower"):
            assert tolerance(band, side) in zoomed[0].contents


SUMMARY = {
    "outcome": "fail",
    "reasons": ["final_error_mm 0.031 > 0.02"],
    "scenario": "exp1",
    "controller": "lugre",
    "description": "the paper's experiment 1",
    "seed": 7,
    "metrics": {"settle_time_s": 1.44, "final_error_mm": 0.031, "bound_switches": 0},
    "started_at": "2026-12-16T08:00:00Z",
}


def test_a_recording_stores_the_blueprint_events_summary_and_bands(tmp_path: Path) -> None:
    rrd = tmp_path / "run.rrd"
    rec = RerunRecording(rrd, recording_id="test-viz", run_name="exp1 / lugre")
    for k in range(20):
        rec.scalar(derived("error_mm"), k, 0.08 * k, 1.0 / (k + 1))
        rec.scalar(COMMANDED_PRESSURE, k, 0.08 * k, 15.0)
        rec.scalar(MEASURED_PRESSURE, k, 0.08 * k, 14.9)
    rec.event(EVENTS_ENTITY, 5, 0.4, "rig entered safe-stop at step 5")
    rec.log_tolerance_bands({"settle": 0.5, "final": 0.02, "unjudged": None}, 19, 0.08)
    rec.log_summary(SUMMARY)
    rec.close()

    verify = subprocess.run(
        ["rerun", "rrd", "verify", str(rrd)], capture_output=True, text=True, check=False
    )
    assert verify.returncode == 0, verify.stderr
    check_blueprint(stored_views(rrd))
    assert stored_texts(rrd, EVENTS_ENTITY) == ["rig entered safe-stop at step 5"]
    (markdown,) = stored_texts(rrd, SUMMARY_ENTITY)
    assert markdown == summary_markdown(SUMMARY)
    assert stored_texts(rrd, SUMMARY_ENTITY, "media_type") == ["text/markdown"]
    assert stored_texts(rrd, tolerance("unjudged", "upper")) == []
    # the bands, buffered until the recording's flush, are stored over steps 0..19
    assert stored_texts(rrd, tolerance("settle", "upper"), "scalars") == [0.5, 0.5]
    assert stored_texts(rrd, tolerance("final", "lower"), "scalars") == [-0.02, -0.02]


def test_a_recording_that_cannot_be_written_raises_at_its_first_use(tmp_path: Path) -> None:
    """The recording opens in a thread of its own: the error of opening it (here ``run.rrd``
    is a directory) is not lost, the first call that sends something raises it."""
    rrd = tmp_path / "run.rrd"
    rrd.mkdir()
    rec = RerunRecording(rrd, recording_id="test-viz", run_name="exp1 / lugre")
    rec.scalar(derived("error_mm"), 0, 0.0, 1.0)  # buffered: nothing to send yet
    rec.log_tolerance_bands({"settle": 0.5}, 10, 0.08)
    with pytest.raises(RuntimeError, match="Failed to create file"):
        rec.wait_open()
    with pytest.raises(RuntimeError, match="Failed to create file"):
        rec.close()


def test_summary_markdown_names_verdict_reasons_metrics_and_scenario() -> None:
    text = summary_markdown(SUMMARY)
    assert text.startswith("# FAIL\n")
    assert "**exp1** with **lugre**" in text
    assert "- final_error_mm 0.031 > 0.02" in text
    assert "| settle_time_s | 1.44 |" in text and "| bound_switches | 0 |" in text
    assert "| seed | 7 |" in text and "the paper's experiment 1" in text
    assert "started_at: `2026-12-16T08:00:00Z`" in text


def test_summary_markdown_reads_the_older_keys_and_missing_ones() -> None:
    text = summary_markdown({"verdict": "pass", "failures": [], "metrics": {"x": None}})
    assert text.startswith("# PASS\n")
    assert "every judged metric within its limit" in text and "| x | — |" in text
    assert summary_markdown({}).startswith("# UNKNOWN\n")


def test_a_view_refuses_two_series_in_one_colour() -> None:
    with pytest.raises(ValueError, match="colour of its own"):
        _series_view("x", ("/a", "first", "measured"), ("/b", "second", "measured"))


def test_bench_run_stores_this_blueprint(tmp_path: Path) -> None:
    out = tmp_path / "run"
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-m", "bench", "run", "exp1", "--controller", "baseline", "--out",
         str(out)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode in (0, 1), done.stderr
    check_blueprint(stored_views(out / "run.rrd"))
    # the layout made before the run has the latency view; the one sent at its end (lockstep:
    # no latency measured) does not
    names_before = {v.name for v in stored_views(out / "run.rrd", 0).values()}
    names_after = {v.name for v in stored_views(out / "run.rrd").values()}
    assert "Latency and jitter (ms)" in names_before - names_after
    assert "Tracking error, zoomed, with tolerance bands (mm)" in names_after
    # rerun's own tools read the file and find the story in the events panel
    verify = subprocess.run(
        ["rerun", "rrd", "verify", str(out / "run.rrd")], capture_output=True, text=True,
        env=env, timeout=120, check=False,
    )  # fmt: skip
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run(
        ["rerun", "rrd", "print", str(out / "run.rrd")], capture_output=True, text=True,
        env=env, timeout=120, check=False,
    )  # fmt: skip
    assert re.search(r"with \d+ rows .* - /bench/events - data columns: \[TextLog", printed.stdout)
    events = stored_texts(out / "run.rrd", EVENTS_ENTITY)
    summary = json.loads((out / "summary.json").read_text())
    assert "|e| first inside the 0.5 mm settle band" in events
    assert f"verdict: {summary['outcome']}" in events
    for reason in summary["reasons"]:  # each reason of the verdict, at its time
        assert f"{summary['outcome'].upper()}: {reason}" in events
    (panel,) = stored_texts(out / "run.rrd", "/bench/summary")
    assert summary["outcome"].upper() in panel and summary["scenario"] in panel
    assert all(f"| {name} |" in panel for name in summary["metrics"])  # every metric, by name
    assert stored_texts(out / "run.rrd", "/bench/summary", "media_type") == ["text/markdown"]
    bands = RrdReader(out / "run.rrd").store().stream().filter(content="/bench/tolerance/**")
    assert len(bands.to_chunks()) >= 4  # settle and site bands, upper and lower
    # traceable: when, how, which code and protocol, and what the DUT was told
    assert summary["started_at"].endswith("Z") or "+00:00" in summary["started_at"]
    assert "bench run exp1" in summary["command"]
    assert len(summary["dbc_sha256"]) == 64
    datasheet = (out / "controller.toml").read_text()
    assert datasheet == (REPO / "controller" / "configs" / "lab.toml").read_text()
    resolved = json.loads((out / "controller_resolved.json").read_text())
    assert resolved["law"] == "baseline" and resolved["class"].endswith("BaselineLaw")
    assert resolved["plant"]["mass_kg"] == 970.0  # the lab datasheet's mass, as the law holds it


def test_bad_input_and_a_run_without_rrd_never_load_rerun(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from bench.cli import main\n"
        "bad = main(['run', 'no-such-scenario'])\n"
        "print(bad, 'rerun' in sys.modules)\n"
        "from bench.run.runner import RunOptions, run_scenario\n"
        "from bench.scenario.load import load_scenario\n"
        "from dataclasses import replace\n"
        "sc = replace(load_scenario('exp1'), duration_s=0.8)\n"
        f"r = run_scenario(sc, RunOptions(out={str(tmp_path / 'r')!r}, record_rrd=False))\n"
        "print(r.summary['steps'], 'rerun' in sys.modules)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env(), timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["2", "False", "11", "False"], done.stdout + done.stderr
    assert (tmp_path / "r" / "can.log").is_file()
    assert not (tmp_path / "r" / "run.rrd").exists()


def test_the_story_of_a_failing_run_tells_each_change_at_its_time() -> None:
    """An error that settles, leaves the site tolerance, comes back; a thrust at its bound; a
    fault window; a safe-stop; the verdict's reasons at the times they refer to."""
    import numpy as np

    from bench.record.story import run_story

    t = np.arange(0, 40.0, 0.5)
    e = np.where(t < 2, -5.0, 0.1)
    e = np.where((t >= 10) & (t < 12), 3.0, e)  # out of the 2 mm site tolerance from 10 to 12 s
    sat = np.where((t >= 1) & (t < 2.5), 2.0, 0.0)
    summary = {
        "outcome": "fail",
        "reasons": [
            "|e| reached 3 mm after it first settled, beyond the 2.0 mm site tolerance",
            "settling time 12 s exceeds its limit 10.0 s (settle_time_s)",
        ],
        "metrics": {"settle_time_s": 12.0},
        "safety": {"safe_stop": True, "at_s": 30.0, "reason": "over-pressure"},
    }
    faults = {"rig": {"sensor": [{"kind": "stuck", "from_s": 20.0, "until_s": 25.0}]}}
    story = [(ev.t_s, ev.text) for ev in run_story({"t_s": t, "error_mm": e, "saturation": sat},
                                                    summary, faults, 5.0)]  # fmt: skip
    texts = {text: at for at, text in story}
    assert texts["|e| first inside the 0.5 mm settle band"] == 2.0
    assert texts["|e| left the 2 mm site tolerance (peak 3 mm in this excursion)"] == 10.0
    assert texts["|e| back inside the 2 mm site tolerance"] == 12.0
    assert texts["settled: |e| < 0.5 mm from here to the end"] == 12.0
    assert texts["thrust at its upper bound (saturated) for 1.50 s"] == 1.0
    assert texts["thrust off its upper bound"] == 2.5
    assert texts["fault injected: faults.rig.sensor[0] (kind = stuck)"] == 20.0
    assert texts["fault ends: faults.rig.sensor[0]"] == 25.0
    assert texts["interlock: the rig entered safe-stop (over-pressure)"] == 30.0
    assert texts[f"FAIL: {summary['reasons'][0]}"] == 10.0  # the worst error after settling
    assert texts[f"FAIL: {summary['reasons'][1]}"] == 12.0  # the settle time
    assert [at for at, _ in story] == sorted(at for at, _ in story)


def test_a_run_that_never_came_into_the_band_says_so() -> None:
    import numpy as np

    from bench.record.story import run_story

    t = np.arange(0, 10.0, 0.5)
    story = [ev.text for ev in run_story({"t_s": t, "error_mm": np.full(t.shape, 4.0)}, {})]
    assert "|e| never came inside the 0.5 mm band" in story
