"""bench export / report / compare / reproduce on real runs: real CAN logs, real PNGs."""

from __future__ import annotations

import csv
import re
import shutil
import tomllib
from pathlib import Path

import can
import numpy as np
import pytest

from bench.cli import main
from bench.record.export import load_series, write_export

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """exp1 with lugre-tuned (twice: the same seed) and with lugre, through ``bench run``."""
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for name, law in (("tuned", "lugre-tuned"), ("tuned_again", "lugre-tuned"), ("lugre", "lugre")):
        folder = root / name
        code = main(
            [
                "run",
                "exp1",
                "--controller",
                law,
                "--out",
                str(folder),
                "--no-rrd",
                "--quiet",
                *(["--no-report"] if name == "tuned_again" else []),
            ]
        )
        assert code in (0, 1)
        out[name] = folder
    return out


def _reference_from_toml(path: Path, t_s: np.ndarray) -> np.ndarray:
    """The documented formula, written out again: x_d(0) + the integral of the operator's
    piecewise-constant speed."""
    doc = tomllib.loads(path.read_text())
    speeds = sorted((s["at_s"], s["mm_per_s"]) for s in doc["trajectory"]["speed"])
    r = np.full(t_s.shape, float(doc["trajectory"]["start_mm"]))
    for i, (at, v) in enumerate(speeds):
        end = speeds[i + 1][0] if i + 1 < len(speeds) else np.inf
        r += v * np.clip(np.minimum(t_s, end) - at, 0.0, None)
    return r


def test_export_error_is_position_minus_reference_at_every_step(runs) -> None:
    s = load_series(runs["tuned"])
    for col in (
        "step",
        "t_s",
        "reference_mm",
        "position_mm",
        "error_mm",
        "thrust_kN",
        "thrust_pressure_MPa",
        "thrust_gauge_MPa",
        "load_gauge_MPa",
        "dut_load_estimate_kN",
        "truth_friction_kN",
        "truth_position_mm",
    ):
        assert col in s, col
    assert len(s["step"]) == 751  # 60 s at 80 ms: steps 0..750
    ref = _reference_from_toml(runs["tuned"] / "scenario.toml", s["t_s"])
    np.testing.assert_allclose(s["reference_mm"], ref, rtol=0, atol=1e-9)
    ok = np.isfinite(s["position_mm"])
    assert ok.all()
    np.testing.assert_array_equal(s["error_mm"], s["position_mm"] - s["reference_mm"])
    assert s["error_mm"][0] == pytest.approx(199.5 - 205.0)
    # the commanded thrust agrees with what the DUT says it commanded, to the DBC's resolution
    both = np.isfinite(s["thrust_kN"]) & np.isfinite(s["dut_thrust_kN"])
    assert np.nanmax(np.abs(s["thrust_kN"][both] - s["dut_thrust_kN"][both])) < 0.05
    # the encoder and the truth agree within one count
    assert np.nanmax(np.abs(s["position_mm"] - s["truth_position_mm"])) <= 0.005 + 1e-9


def test_export_position_is_the_logged_rig_feedback(runs) -> None:
    """Independent decode of the log with cantools' own database: same encoder values."""
    from protocol import codec

    db = codec.load()
    positions = []
    for msg in can.LogReader(str(runs["tuned"] / "can.log")):
        if msg.arbitration_id == db.frame_id("RigFeedback"):
            positions.append(
                float(db.decode(msg.arbitration_id, msg.data).signals["EncoderPosition"])
            )
    s = load_series(runs["tuned"])
    assert positions[: len(s["position_mm"])] == pytest.approx(list(s["position_mm"]))


def test_export_csv_and_parquet_round_trip(runs, tmp_path) -> None:
    s = load_series(runs["tuned"])
    path = tmp_path / "s.csv"
    assert main(["export", str(runs["tuned"]), "-o", str(path)]) == 0
    with path.open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:7] == [
        "step",
        "t_s",
        "reference_mm",
        "position_mm",
        "error_mm",
        "thrust_kN",
        "thrust_pressure_MPa",
    ]
    assert len(rows) == len(s["step"])
    for k in (0, 100, 750):
        assert float(rows[k]["error_mm"]) == pytest.approx(s["error_mm"][k], abs=1e-9)
        assert float(rows[k]["position_mm"]) == s["position_mm"][k]
        assert int(rows[k]["step"]) == k
    import pyarrow.parquet as pq

    pq_path = write_export(runs["tuned"], tmp_path / "s.parquet", "parquet")
    table = pq.read_table(pq_path)
    np.testing.assert_allclose(table.column("error_mm").to_numpy(), s["error_mm"], atol=1e-9)
    assert table.column("step").type.bit_width == 64


def test_export_rounds_each_column_to_its_resolution(runs, tmp_path) -> None:
    """No float noise (``205.04000000000002``): a DBC signal at its scale's decimals (the
    encoder's 0.005 mm: 3), a derived column (the reference) to 1e-9."""
    from bench.record.export import column_decimals
    from protocol import codec

    db = codec.load()
    assert column_decimals("position_mm") == 3
    assert db.message("RigFeedback").get_signal_by_name("EncoderPosition").scale == 0.005
    assert column_decimals("thrust_pressure_MPa") == 3
    assert column_decimals("reference_mm") == 9
    path = tmp_path / "s.csv"
    assert main(["export", str(runs["tuned"]), "-o", str(path)]) == 0
    text = path.read_text()
    assert not re.search(r"\d\.\d*(0000000|9999999)\d", text), "float noise in the export"
    with path.open() as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for column in ("position_mm", "thrust_pressure_MPa"):
            decimals = row[column].partition(".")[2]
            assert len(decimals) <= 3, (column, row[column])


def test_export_rejects_bad_input_with_exit_2(runs, tmp_path, capsys) -> None:
    assert main(["export", str(runs["tuned"]), "--format", "xlsx"]) == 2
    assert main(["export", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "command",
    [
        ["report", "{run}", "-o", "{out}"],
        ["compare", "{run}", "{run}", "-o", "{out}"],
        ["export", "{run}", "-o", "{out}/series.csv"],
        ["export", "{run}", "--format", "parquet", "-o", "{out}/series.parquet"],
        ["reproduce", "--out", "{out}", "--scenarios", "exp1", "--laws", "pid"],
        ["campaign", "{campaign}", "--out", "{out}"],
    ],
)
@pytest.mark.parametrize("out_is", ["a file", "under a file"])
def test_an_output_path_that_cannot_be_made_is_one_line_and_exit_2(
    runs, tmp_path, capsys, command: list[str], out_is: str
) -> None:
    """Before any work (no run, no cluster): the option, the path and the system's reason."""
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    out = blocker if out_is == "a file" else blocker / "sub"
    campaign = tmp_path / "c.toml"
    campaign.write_text('name = "c"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n')
    fill = {"run": str(runs["tuned"]), "out": str(out), "campaign": str(campaign)}
    assert main([part.format(**fill) for part in command]) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("bench: error: "), err
    assert str(out) in lines[0] and "Traceback" not in err
    assert blocker.read_text() == "not a folder"  # loses nothing


@pytest.mark.parametrize(
    "damage", [b"\x00\xff not text\n", b"(1.0) can0 ZZZ#GG R\n"], ids=["binary", "bad line"]
)
def test_a_damaged_can_log_is_one_line_naming_it(runs, tmp_path, capsys, damage: bytes) -> None:
    run = tmp_path / "damaged"
    shutil.copytree(runs["tuned"], run)
    log = run / "can.log"
    log.write_bytes(log.read_bytes() + damage)
    for command in (["report", str(run)], ["export", str(run)], ["compare", str(run), str(run)]):
        assert main(command) == 2, command
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith(f"bench: error: {log}: not a candump log")
        assert "after frame " in lines[0] and "Traceback" not in err


def _check_html(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8")
    images = re.findall(r'<img src="([^"]+)"', text)
    assert images
    for name in images:
        png = path.parent / name
        assert png.is_file(), name
        assert png.read_bytes()[:8] == PNG_MAGIC, name
    return images


def test_bench_run_writes_a_report_unless_told_not_to(runs) -> None:
    html = runs["tuned"] / "report.html"
    images = _check_html(html)
    assert len(images) == 6
    text = html.read_text()
    for word in ("Scenario exp1", "final error", "lugre-tuned", 'id="verdict"'):
        assert word in text
    # the verdict and the measurements come before any figure; the error and thrust first
    assert text.index('id="verdict"') < text.index("measurements") < text.index("<img")
    assert images[:2] == ["report_error.png", "report_thrust.png"]
    assert " um" not in text and "(um)" not in text
    assert not (runs["tuned_again"] / "report.html").exists()


def test_report_overlays_several_runs(runs, tmp_path) -> None:
    out = tmp_path / "overlay"
    assert main(["report", str(runs["tuned"]), str(runs["lugre"]), "-o", str(out)]) == 0
    _check_html(out / "report.html")
    text = (out / "report.html").read_text()
    assert "lugre-tuned / exp1" in text and "lugre / exp1" in text
    assert main(["report", str(tmp_path)]) == 2


def test_compare_a_run_with_itself_reports_no_difference(runs, capsys) -> None:
    code = main(["compare", str(runs["tuned"]), str(runs["tuned"]), "--no-report"])
    out = capsys.readouterr().out
    assert code == 0
    assert "no difference" in out and "CAN streams: identical" in out


def test_compare_two_runs_of_the_same_seed_are_identical(runs) -> None:
    from bench.report.compare import compare_runs

    c = compare_runs(runs["tuned"], runs["tuned_again"])
    assert c.identical, (c.differing, [d.text() for d in c.divergences])


def test_compare_lugre_against_lugre_tuned_names_what_differs(runs, tmp_path, capsys) -> None:
    out = tmp_path / "cmp"
    code = main(["compare", str(runs["tuned"]), str(runs["lugre"]), "-o", str(out)])
    text = capsys.readouterr().out
    assert code == 1  # the paper's law settles 3.8 s later and ends 0.12 mm off: worse
    assert "final_error_mm" in text and "WORSE" in text
    assert re.search(r"Controller: frame \d+ \(step \d+\) ThrustCmd: .*ThrustPressure", text)
    _check_html(out / "report.html")
    # the other way round the errors and the settle time got better; only the time at a thrust
    # bound grew (0 -> 0.27 %), worse by its direction unless a tolerance allows it
    capsys.readouterr()
    assert main(["compare", str(runs["lugre"]), str(runs["tuned"]), "--no-report"]) == 1
    text = capsys.readouterr().out
    assert "worse beyond the tolerance: saturated_fraction" in text
    assert re.search(r"settle_time_s .* better", text)
    argv = ["compare", str(runs["lugre"]), str(runs["tuned"]), "--no-report"]
    assert main([*argv, "--tolerance", "saturated_fraction=0.01"]) == 0


def test_compare_tolerance(runs, capsys) -> None:
    from bench.report.compare import Tolerance, compare_metrics, parse_tolerance

    tol = parse_tolerance(["0.1", "final_error_mm=0.5"])
    assert tol == Tolerance(0.1, {"final_error_mm": 0.5})
    rows = {
        r.name: r
        for r in compare_metrics(
            {"final_error_mm": 0.1, "rms_error_mm": 1.0, "settle_time_s": 2.0, "peak_thrust_kN": 1},
            {
                "final_error_mm": 0.5,
                "rms_error_mm": 1.2,
                "settle_time_s": None,
                "peak_thrust_kN": 9,
            },
            tol,
        )
    }
    assert not rows["final_error_mm"].worse  # within the absolute 0.5 mm
    assert rows["rms_error_mm"].worse  # 20 % > 10 %
    assert rows["settle_time_s"].worse  # never settled any more
    assert not rows["peak_thrust_kN"].worse and rows["peak_thrust_kN"].differs  # either way
    assert main(["compare", str(runs["tuned"]), str(runs["lugre"]), "--tolerance", "x=-1"]) == 2
    assert "--tolerance" in capsys.readouterr().err


def test_reproduce_writes_the_paper_layout_the_claims_and_the_unknowns(tmp_path) -> None:
    from bench.report.reproduce import reproduce

    html = reproduce(tmp_path / "rep", scenarios=("exp1",), laws=("lugre", "baseline"), quiet=True)
    images = _check_html(html)
    assert "exp1_displacement.png" in images and "experiments_error.png" in images
    page = html.read_text()
    claims = (tmp_path / "rep" / "claims.md").read_text()
    table, _, unknowns = claims.partition("\n\n")
    assert table.startswith("| section | claim of the paper | measured | reproduced? |")
    assert "About 20 s" in table and "Within the 2 mm site tolerance" in table
    for line in table.splitlines()[2:]:
        assert line.count(" | ") == 3, line  # no stray pipes inside a cell
    # the paper's law on the lab, the lab reading: settled well inside 20 s, under 0.2 mm
    about_20 = next(line for line in table.splitlines() if "About 20 s" in line)
    assert about_20.endswith("| yes |"), about_20
    # what the paper does not give: the lab friction's alternative was run for exp1
    assert "the lab rig's friction" in unknowns and "x1.5" in unknowns
    assert (tmp_path / "rep" / "runs" / "lab-friction" / "exp1_lugre" / "summary.json").is_file()
    # verdict words coloured; each run links its own report and recording, which exist
    assert '<td class="yes">yes</td>' in page
    for law in ("lugre", "baseline"):
        for name in ("report.html", "run.rrd"):
            assert f'href="runs/exp1_{law}/{name}"' in page
            assert (tmp_path / "rep" / "runs" / f"exp1_{law}" / name).is_file()
    assert "0.0000" not in page  # figures at the sensor's resolution


def test_every_metric_has_a_direction_and_worse_is_said_where_it_is_worse(capsys) -> None:
    from dataclasses import fields

    from bench.report.compare import Tolerance, compare_metrics
    from bench.run.metrics import Metrics
    from bench.scenario.metric_info import METRICS

    assert {f.name for f in fields(Metrics)} <= set(METRICS)
    rows = {
        r.name: r
        for r in compare_metrics(
            {"max_error_after_first_settle_mm": 0.445, "settle_time_s": 9.0},
            {"max_error_after_first_settle_mm": 80.45, "settle_time_s": 5.0},
            Tolerance(),
        )
    }
    assert rows["max_error_after_first_settle_mm"].worse
    assert rows["settle_time_s"].better and not rows["settle_time_s"].worse


def test_compare_writes_beside_the_runs_never_in_the_current_folder(
    runs, tmp_path, monkeypatch, capsys
) -> None:
    monkeypatch.chdir(tmp_path)
    code = main(["compare", str(runs["lugre"]), str(runs["tuned"])])
    assert code in (0, 1)
    assert list(tmp_path.iterdir()) == []  # nothing in the current folder
    beside = runs["lugre"].parent / "compare-lugre-vs-tuned" / "report.html"
    assert beside.is_file()
    assert f"report: {beside}" in capsys.readouterr().out


def test_the_measurements_carry_limit_margin_and_result() -> None:
    from bench.report.measures import measurements
    from bench.scenario.model import Expect

    measured = measurements(
        {"settle_time_s": 33.12, "final_error_mm": 0.003, "max_error_after_first_settle_mm": 2.425,
         "rms_error_mm": 0.1, "final_position_mm": 250.0},
        Expect(settle_time_s_max=20.0, final_error_mm_max=0.2),
        realtime=False,
        period_s=0.08,
    )  # fmt: skip
    by = {m.info.name: m for m in measured}
    assert [m.passed for m in measured[:3]] == [False, False, True]  # failed first
    assert by["settle_time_s"].margin == pytest.approx(-13.12)
    assert by["max_error_after_first_settle_mm"].limit == 2.0  # the site tolerance
    assert by["rms_error_mm"].passed is None and by["rms_error_mm"].limit is None


@pytest.mark.parametrize("realtime", [False, True])
@pytest.mark.parametrize(
    "expect",
    [
        {},
        {"settle_time_s_max": 10.0, "final_error_mm_max": 0.5},
        {"rms_error_mm_max": 0.05, "saturated_fraction_max": 0.1},
        {"max_error_after_settle_mm_max": 0.3, "command_latency_ms_p99_max": 20.0},
        {"final_error_mm_max": 0.2, "safe_stop": True},
    ],
)
def test_the_report_fails_what_the_judge_fails_by_the_same_limits(
    expect: dict, realtime: bool
) -> None:
    """The measurements table and the verdict read one table of limits: a metric is FAIL in the
    report exactly when the judge names it among its reasons, against the same limit."""
    from bench.report.measures import measurements
    from bench.run.metrics import Findings, Metrics, judge
    from bench.scenario.metric_info import METRICS, SITE_TOLERANCE_METRIC
    from bench.scenario.model import Expect

    metrics = Metrics(
        settle_time_s=12.0, final_error_mm=0.3, rms_error_mm=0.1, max_error_mm=3.0,
        max_error_after_settle_mm=0.4, max_error_after_first_settle_mm=2.5, peak_thrust_kN=90.0,
        saturated_fraction=0.2, bound_switches=1, final_position_mm=250.0,
        dut_reference_offset_mm_max=0.0, command_latency_ms_p99=30.0, sync_jitter_ms_max=5.0,
    )  # fmt: skip
    _, reasons = judge(metrics, Expect(**expect), Findings(realtime=realtime, period_s=0.08))
    named = {n for n in METRICS for r in reasons if r.endswith((f"({n})", f"; {n})"))}
    if any("site tolerance" in r for r in reasons):
        named.add(SITE_TOLERANCE_METRIC)
    measured = measurements(metrics.as_dict(), Expect(**expect), realtime, 0.08)
    assert {m.info.name for m in measured if m.passed is False} == named
    for m in measured:
        if m.limit is not None and m.info.name in named and m.info.name != SITE_TOLERANCE_METRIC:
            assert any(f"exceeds its limit {m.limit} " in r for r in reasons), (m, reasons)


def test_a_run_that_never_settled_gets_a_true_title(runs, tmp_path) -> None:
    """The zoomed error's title says "never settled", not "after settling (from 0.00 s)"; a
    band beyond the axis is not in its legend."""
    import dataclasses

    from matplotlib.figure import Figure

    from bench.record.run_data import read_run
    from bench.report.plots import fig_error

    run = read_run(runs["tuned"])
    never = dataclasses.replace(run, summary={**run.summary, "metrics": {"settle_time_s": None}})
    ax = Figure().add_subplot()
    fig_error([never], ax, zoom=True)
    assert ax.get_title() == "tracking error against its bands (never settled)"
    ax = Figure().add_subplot()
    fig_error([run], ax, zoom=True)
    assert ax.get_title().startswith("tracking error after settling (settled at ")
    lim = ax.get_ylim()[1]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert all(float(re.findall(r"([\d.]+) mm", t)[0]) <= lim for t in legend if "mm" in t)
    anchor = ax.get_legend().get_bbox_to_anchor()
    assert anchor.x0 >= ax.bbox.x1  # right of the axes: never on the data


@pytest.mark.parametrize("controller", ["lugre-tuned", "site_laws.north_drive:GainScheduledLuGre"])
def test_every_legend_of_a_run_report_lies_inside_its_figure(runs, tmp_path, controller) -> None:
    """A run of a controller with a long name (a user's ``module:Class``) gets a figure wide
    enough for its legend; the axes keep their size."""
    import dataclasses

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from bench.record.run_data import read_run
    from bench.report.plots import DPI, fig_thrust, figure, save

    run = read_run(runs["tuned"])
    run = dataclasses.replace(run, summary={**run.summary, "controller": controller})
    fig, (ax,) = figure(1, 3.2)
    fig_thrust([run, run], ax)
    axes_in = ax.get_position().width * fig.get_figwidth()
    save(fig, tmp_path, "thrust.png")
    fig.set_dpi(DPI)  # as saved
    renderer = FigureCanvasAgg(fig).get_renderer()
    legend = ax.get_legend().get_window_extent(renderer)
    assert fig.bbox.x0 <= legend.x0 and legend.x1 <= fig.bbox.x1
    assert not legend.overlaps(ax.get_window_extent(renderer))  # right of the data
    assert ax.get_position().width * fig.get_figwidth() == pytest.approx(axes_in)
