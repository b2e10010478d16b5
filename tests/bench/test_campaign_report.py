"""The campaign report as a person reads it: the verdict banner first, figures whose titles fit,
whose axes name the metric with its unit and whose legend stays off the data.

Rows are made here (as the campaign's table holds them); no cluster runs.
"""

from __future__ import annotations

import html
import re
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import pytest

from bench.campaign.boxplot import TITLE_CHAR_PX
from bench.campaign.file import parse_campaign
from bench.campaign.report import (
    BANNER_CELLS,
    figure_metrics,
    figure_svg,
    verdict,
    write_report,
)
from bench.scenario.metric_info import METRICS, info

CAMPAIGN = parse_campaign('name = "look"\nscenarios = ["exp1"]\ncontrollers = ["pid"]\n')
INFO = {
    "outcomes": {},
    "exit_code": 1,
    "scheduler": "LocalCluster",
    "ran": 3,
    "resumed": 0,
    "wall_s": 2.0,
}


def row(
    cell: str,
    outcome: str = "pass",
    *,
    scenario: str = "tiny",
    controller: str = "pid",
    perturb: str = "nominal",
    reasons: str = "",
    **metrics: float | None,
) -> dict[str, Any]:
    return {
        "cell": cell,
        "scenario": scenario,
        "controller": controller,
        "seed": 0,
        "perturb": perturb,
        "outcome": outcome,
        "reasons": reasons,
        "run_folder": f"runs/{cell}",
        "final_error_mm": 0.1,
        "peak_thrust_kN": 100.0,
        **metrics,
    }


ROWS = [
    row("a", final_error_mm=0.2),
    row("b", perturb="soft", final_error_mm=0.09),
    row(
        "c",
        "fail",
        perturb="stuck",
        reasons="final error 2.006 mm exceeds its limit 0.5 mm (final_error_mm) | "
        "|e| reached 3.9 mm after it first settled, beyond the 2.0 mm site tolerance",
        final_error_mm=2.006,
    ),
]


SVG = "{http://www.w3.org/2000/svg}"


def _svg(rows: list[dict[str, Any]], metric: str) -> ElementTree.Element:
    drawing = figure_svg(rows, metric)
    assert drawing is not None
    return ElementTree.fromstring(drawing)


def _texts(root: ElementTree.Element, cls: str) -> list[str]:
    return ["".join(e.itertext()) for e in root.iter(f"{SVG}text") if e.get("class") == cls]


def _check_figure(root: ElementTree.Element) -> None:
    """Every title line fits the figure's width (at the widest a character of its font is);
    the legend lies below the axes of its panel, never on the data."""
    width = float(root.get("width", "0"))
    for title in (e for e in root.iter(f"{SVG}text") if e.get("class") == "title"):
        lines = [s.text or "" for s in title.iter(f"{SVG}tspan")]
        assert lines and all(len(line) * TITLE_CHAR_PX <= width for line in lines), lines
    axes = [e for e in root.iter(f"{SVG}rect") if e.get("class") == "axes"]
    bottoms = [float(a.get("y", "0")) + float(a.get("height", "0")) for a in axes]
    for group in (g for g in root.iter(f"{SVG}g") if g.get("class") == "legend"):
        y = float(next(group.iter(f"{SVG}text")).get("y", "0"))
        assert any(0 < y - bottom < 60 for bottom in bottoms), (y, bottoms)


def test_the_y_axis_names_the_metric_in_words_with_its_si_unit() -> None:
    root = _svg(ROWS, "final_error_mm")
    assert _texts(root, "ylabel") == ["final error / mm"]
    assert _texts(root, "title") == ["tiny: final error per perturbation and controller"]
    _check_figure(root)
    settle = _svg([row("a", settle_time_s=5.5), row("b", settle_time_s=9.0)], "settle_time_s")
    assert _texts(settle, "ylabel") == ["settling time / s"]
    # every metric a run measures has words and a unit of its own (or none: a count, a share)
    assert info("peak_thrust_kN").axis == "peak thrust / kN"
    assert info("bound_switches").axis == "switches between thrust bounds"
    assert all("_" not in m.label for m in METRICS.values())


def test_a_long_title_is_wrapped_inside_the_figure_and_the_legend_stays_off_the_data() -> None:
    name = "a_scenario_with_a_very_long_name_from_a_user_file_of_the_north_drive"
    rows = [
        row(f"{name}-{c}-{p}", scenario=name, controller=c, perturb=p, final_error_mm=v)
        for c, v in (("pid", 0.1), ("lugre-tuned-for-the-machine", 0.3))
        for p in ("nominal", "soft")
    ] + [row("other", scenario="exp2", final_error_mm=0.5)]
    root = _svg(rows, "final_error_mm")
    titles = [e for e in root.iter(f"{SVG}text") if e.get("class") == "title"]
    assert len(titles) == 2  # a panel per scenario
    lines = [s.text or "" for s in titles[0].iter(f"{SVG}tspan")]
    assert len(lines) > 1  # wrapped, a word too long for a line broken
    said = f"{name}: final error per perturbation and controller"
    assert re.sub(r"\s", "", "".join(lines)) == re.sub(r"\s", "", said)
    _check_figure(root)


def test_a_cell_that_did_not_pass_is_marked_and_said_in_the_legend() -> None:
    root = _svg(ROWS, "final_error_mm")
    legend = [
        "".join(next(g.iter(f"{SVG}text")).itertext())
        for g in root.iter(f"{SVG}g")
        if g.get("class") == "legend"
    ]
    assert legend == ["pid", "did not pass"]
    crosses = [e for e in root.iter(f"{SVG}path") if e.get("class") == "failed"]
    assert len(crosses) == 2  # the failed cell's point and the legend's mark
    passed = _svg(ROWS[:2], "final_error_mm")
    assert not [e for e in passed.iter(f"{SVG}path") if e.get("class") == "failed"]


def test_a_constant_metric_gets_no_figure() -> None:
    assert figure_metrics(ROWS) == ["final_error_mm"]  # the peak thrust is 100 kN in every cell


def _banner(page: str) -> str:
    found = re.search(r'<div class="verdict[^"]*" id="verdict">(.*?)</div>', page, re.S)
    assert found, page[:500]
    return found.group(1)


def test_the_banner_says_how_many_passed_and_names_each_failed_cell_with_its_reasons(
    tmp_path: Path,
) -> None:
    (tmp_path / "runs" / "c").mkdir(parents=True)
    (tmp_path / "runs" / "c" / "report.html").write_text("report of c")
    path = write_report(ROWS, tmp_path, CAMPAIGN, {**INFO, "outcomes": {"pass": 2, "fail": 1}})
    page = path.read_text()
    assert page.index('id="verdict"') < page.index("<h2>")  # before anything else
    banner = _banner(page)
    text = html.unescape(re.sub(r"<[^>]+>", " ", banner))
    assert "FAIL" in text and "2 of 3 cells passed, 1 failed" in text
    assert '<a href="runs/c/report.html">c</a>' in banner  # linked to the cell's own report
    assert "final error 2.006 mm exceeds its limit 0.5 mm (final_error_mm); |e| reached" in text
    assert ">a<" not in banner and ">b<" not in banner  # the passed cells are not listed
    assert 'class="verdict fail"' in page
    assert '<th title="final_error_mm">final error / mm</th>' in page
    assert '<img src="figures/final_error_mm.svg" alt="final error / mm">' in page


def test_the_banner_puts_cells_that_could_not_run_first_and_counts_the_rest() -> None:
    rows = [row(f"f{i}", "fail", reasons=f"fail {i}", max_error_mm=float(i)) for i in range(12)]
    rows.append(row("crashed", "error", reasons="the bench run was killed by SIGKILL"))
    rows.append(row("fine"))
    banner = verdict(rows, Path("/nowhere"), CAMPAIGN)
    text = html.unescape(re.sub(r"<[^>]+>", " ", banner))
    assert 'class="verdict error"' in banner and "ERROR" in text
    assert "1 of 14 cells passed, 12 failed, 1 could not run" in text
    items = re.findall(r"<li>(.*?)</li>", banner)
    assert len(items) == BANNER_CELLS + 1
    assert "crashed" in items[0] and "SIGKILL" in items[0]
    assert "f11" in items[1]  # then the failed, worst first
    assert "and 5 more that did not pass" in html.unescape(items[-1])


def test_every_cell_passed_says_so() -> None:
    text = re.sub(r"<[^>]+>", " ", verdict(ROWS[:2], Path("/nowhere"), CAMPAIGN))
    assert "PASS" in text and "2 of 2 cells passed" in text
    assert "every cell is within its limits" in text


@pytest.mark.parametrize(
    ("run", "said"),
    [
        ({"ran": 3, "resumed": 0, "wall_s": 2.04}, "3 cells ran on LocalCluster in 2.0 s."),
        (
            {"ran": 1, "resumed": 2, "wall_s": 1.0, "earlier": {"ran": 3, "wall_s": 9.0}},
            "1 cells ran on LocalCluster in 1.0 s; 2 were complete from an earlier run "
            "(3 cells in 9.0 s).",
        ),
        (
            {"ran": 0, "resumed": 3, "wall_s": 0.01, "earlier": {"ran": 3, "wall_s": 9.0}},
            "No cell ran now: 3 were complete from an earlier run (3 cells in 9.0 s).",
        ),
    ],
)
def test_the_report_says_how_the_cells_ran(tmp_path: Path, run: dict, said: str) -> None:
    page = write_report(ROWS, tmp_path, CAMPAIGN, {**INFO, **run}).read_text()
    assert said in page
    assert "0 cells ran" not in page
