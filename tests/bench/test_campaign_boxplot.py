"""The campaign report's SVG box plots: the numbers a box shows, the axis, the document."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from bench.campaign.boxplot import Panel, box, nice_ticks, quantile, svg
from bench.campaign.report import figure_svg

SVG = "{http://www.w3.org/2000/svg}"


@pytest.mark.parametrize("n", [1, 2, 5, 10, 101])
def test_quartiles_interpolate_as_numpy_percentile(n: int) -> None:
    values = sorted(np.random.default_rng(n).normal(3.0, 2.0, n).tolist())
    for q in (0.0, 0.25, 0.5, 0.75, 1.0):
        assert quantile(values, q) == pytest.approx(np.percentile(values, 100 * q))


def test_whiskers_stop_at_the_last_value_within_one_and_a_half_boxes() -> None:
    values = [1.0, 2.0, 3.0, 4.0, 5.0, 100.0]
    b = box(values)
    assert (b.q1, b.median, b.q3) == pytest.approx((2.25, 3.5, 4.75))
    assert b.low == 1.0 and b.high == 5.0  # 100 lies beyond q3 + 1.5 IQR = 8.5
    assert box([7.0]) == box([7.0, 7.0])  # one value: every number is that value


@pytest.mark.parametrize(
    ("lo", "hi"), [(0.0, 1.0), (0.013, 0.0171), (-250.0, 1210.0), (5.0, 5.0), (1e6, 1.3e6)]
)
def test_ticks_are_round_and_cover_the_values(lo: float, hi: float) -> None:
    ticks = nice_ticks(lo, hi)
    assert 3 <= len(ticks) <= 12
    assert ticks[0] <= lo and ticks[-1] >= hi
    steps = np.diff(ticks)
    assert np.allclose(steps, steps[0])
    mantissa = steps[0] / 10 ** np.floor(np.log10(steps[0]))
    assert min(abs(mantissa - m) for m in (1.0, 2.0, 5.0)) < 1e-9


def test_the_document_has_a_box_and_a_point_per_value_in_each_panel() -> None:
    panels = [
        Panel(
            "exp1", {"nominal": {"pid": [1.0, 2.0, 3.0], "lugre": [0.5]}, "soft": {"pid": [4.0]}}
        ),
        Panel("exp2", {"nominal": {"pid": [10.0], "lugre": []}, "soft": {"pid": [], "lugre": []}}),
    ]
    root = ET.fromstring(svg("final error", "final error / mm", panels, ["pid", "lugre"]))
    assert root.tag == f"{SVG}svg"
    rects = root.findall(f"{SVG}rect")
    assert len(rects) == 1 + 2 + 3 + 1  # background, a frame per panel, the boxes
    circles = list(root.iter(f"{SVG}circle"))
    assert len(circles) == 6 + 2 * 2  # every value, and the legend's dots in each panel
    texts = ["".join(t.itertext()) for t in root.iter(f"{SVG}text")]
    assert any(t.startswith("exp1: final error per perturbation") for t in texts)
    assert texts.count("soft") == 2 and texts.count("lugre") == 2


def test_a_report_figure_escapes_names_and_skips_a_metric_no_run_has() -> None:
    rows = [
        {"scenario": "a<b", "perturb": "p&q", "controller": "pid", "max_error_mm": 1.0},
        {"scenario": "a<b", "perturb": "p&q", "controller": "pid", "max_error_mm": 2.0},
    ]
    drawing = figure_svg(rows, "max_error_mm")
    assert drawing is not None
    texts = ["".join(t.itertext()) for t in ET.fromstring(drawing).iter(f"{SVG}text")]
    assert "p&q" in texts and any(t.startswith("a<b:") for t in texts)
    assert figure_svg(rows, "settle_time_s") is None
