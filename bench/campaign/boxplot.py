"""Box plots of one metric as an SVG document: the campaign report's distribution figures.

Written as text, in the client, in a few milliseconds per figure (matplotlib's import alone costs
about half a second in every process that draws). One panel per scenario (scenarios differ in
scale), one group of boxes per perturbation, one box per controller with every run's value as a
point on top. A box spans the quartiles (linear interpolation, as ``numpy.percentile``), its line
is the median, its whiskers reach the most extreme values within 1.5 times the interquartile
range of the box (matplotlib's default); no value is left out, every one is a point.
"""

from __future__ import annotations

import html
import math
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

#: matplotlib's ``tab10`` colours, in its order (controller ``j`` gets colour ``j % 10``)
COLOURS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)
PANEL_HEIGHT_PX = 250
LEFT_PX, RIGHT_PX, TOP_PX, BOTTOM_PX = 70, 20, 28, 46
GROUP_WIDTH_PX = 70  # per controller in a perturbation's group
MIN_WIDTH_PX = 450
FONT = 'font-family="sans-serif" font-size="11"'
TITLE_FONT = 'font-family="sans-serif" font-size="12"'
#: the widest a character of the title's font is, on average, in px (sans-serif at 12 px:
#: 6.1 px in Chromium's DejaVu Sans; the margin keeps a wrapped title inside the figure)
TITLE_CHAR_PX = 7.0
TITLE_LINE_PX = 15


@dataclass(frozen=True)
class Box:
    """The five numbers a box shows: whiskers, quartiles, median."""

    low: float
    q1: float
    median: float
    q3: float
    high: float


def quantile(sorted_values: Sequence[float], q: float) -> float:
    """The ``q`` quantile of ``sorted_values`` by linear interpolation between order
    statistics (``numpy.percentile``'s default)."""
    position = q * (len(sorted_values) - 1)
    below = math.floor(position)
    above = min(below + 1, len(sorted_values) - 1)
    fraction = position - below
    return sorted_values[below] + (sorted_values[above] - sorted_values[below]) * fraction


def box(values: Sequence[float]) -> Box:
    """The box of ``values`` (at least one)."""
    data = sorted(values)
    q1, median, q3 = (quantile(data, q) for q in (0.25, 0.5, 0.75))
    reach = 1.5 * (q3 - q1)
    low = min(v for v in data if v >= q1 - reach)
    high = max(v for v in data if v <= q3 + reach)
    return Box(low, q1, median, q3, high)


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """About ``count`` round tick values covering ``[lo, hi]`` (steps of 1, 2 or 5 x 10^k)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        pad = 0.5 * abs(hi) if hi else 1.0
        lo, hi = lo - pad, hi + pad
    raw = (hi - lo) / max(1, count)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)
    first, last = math.floor(lo / step), math.ceil(hi / step)
    return [round(k * step, 12) for k in range(first, last + 1)]


def _label(value: float) -> str:
    return f"{value:.6g}"


@dataclass(frozen=True)
class Panel:
    """One scenario's values: ``values[perturbation][controller]`` (empty lists allowed);
    ``passed`` the same shape, False for a cell that did not pass (drawn as a cross; all
    passed when absent)."""

    title: str
    values: dict[str, dict[str, list[float]]]
    passed: dict[str, dict[str, list[bool]]] = field(default_factory=dict)

    def passed_of(self, perturb: str, controller: str) -> list[bool]:
        given = self.passed.get(perturb, {}).get(controller)
        return given if given is not None else [True] * len(self.values[perturb][controller])


def title_lines(text: str, width_px: float) -> list[str]:
    """``text`` wrapped into lines that fit ``width_px`` (estimated by :data:`TITLE_CHAR_PX`)."""
    return textwrap.wrap(text, max(12, int(width_px / TITLE_CHAR_PX))) or [""]


def svg(label: str, axis: str, panels: Sequence[Panel], controllers: Sequence[str]) -> str:
    """The SVG document of ``panels`` (one under the other), boxes coloured by controller:
    ``label`` is the metric in words (the titles), ``axis`` the y axis ("final error / mm")."""
    perturbs = list(panels[0].values) if panels else []
    boxes = len(perturbs) * len(controllers)
    plot_w = max(MIN_WIDTH_PX - LEFT_PX - RIGHT_PX, GROUP_WIDTH_PX * boxes)
    width = LEFT_PX + plot_w + RIGHT_PX
    titles = [title_lines(_title(p, label), width - 10) for p in panels]
    heights = [
        TOP_PX + TITLE_LINE_PX * (len(lines) - 1) + PANEL_HEIGHT_PX + BOTTOM_PX for lines in titles
    ]
    height = sum(heights)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" role="img" aria-label="{html.escape(axis)}">',
        f'<rect width="{width}" height="{height}" fill="white"/>',
    ]
    top = 0.0
    for panel, lines, panel_h in zip(panels, titles, heights, strict=True):
        parts.append(_panel(axis, panel, lines, controllers, top, plot_w, width))
        top += panel_h
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def _title(panel: Panel, label: str) -> str:
    return f"{panel.title}: {label} per perturbation and controller"


def _panel(
    axis: str,
    panel: Panel,
    title: Sequence[str],
    controllers: Sequence[str],
    top: float,
    plot_w: float,
    width: float,
) -> str:
    perturbs = list(panel.values)
    failed_seen = False
    every = [v for by_c in panel.values.values() for vs in by_c.values() for v in vs]
    ticks = nice_ticks(min(every), max(every)) if every else []
    lo, hi = (ticks[0], ticks[-1]) if len(ticks) > 1 else (0.0, 1.0)
    y0 = top + TOP_PX + TITLE_LINE_PX * (len(title) - 1)
    y1 = y0 + PANEL_HEIGHT_PX

    def y(value: float) -> float:
        return y1 - (value - lo) / (hi - lo) * (y1 - y0)

    x0 = LEFT_PX
    group_w = plot_w / max(1, len(perturbs))
    box_w = group_w * 0.8 / max(1, len(controllers))
    lines = "".join(
        f'<tspan x="{width / 2:.1f}" dy="{0 if k == 0 else TITLE_LINE_PX}">'
        f"{html.escape(line)}</tspan>"
        for k, line in enumerate(title)
    )
    out = [
        f'<text class="title" y="{top + 17:.1f}" text-anchor="middle" {TITLE_FONT}>{lines}</text>',
        f'<rect class="axes" x="{x0}" y="{y0:.1f}" width="{plot_w:.1f}" '
        f'height="{PANEL_HEIGHT_PX}" fill="none" stroke="#333"/>',
    ]
    for tick in ticks:
        out.append(
            f'<line x1="{x0}" x2="{x0 + plot_w:.1f}" y1="{y(tick):.1f}" y2="{y(tick):.1f}" '
            f'stroke="#ddd"/><text x="{x0 - 5}" y="{y(tick) + 4:.1f}" text-anchor="end" '
            f"{FONT}>{_label(tick)}</text>"
        )
    out.append(
        f'<text class="ylabel" transform="translate(14,{(y0 + y1) / 2:.1f}) rotate(-90)" '
        'text-anchor="middle" '
        f"{FONT}>{html.escape(axis)}</text>"
    )
    for i, perturb in enumerate(perturbs):
        centre = x0 + group_w * (i + 0.5)
        out.append(
            f'<text x="{centre:.1f}" y="{y1 + 16:.1f}" text-anchor="middle" {FONT}>'
            f"{html.escape(perturb)}</text>"
        )
        for j, controller in enumerate(controllers):
            values = panel.values[perturb].get(controller, [])
            if values:
                x = x0 + group_w * i + group_w * 0.1 + box_w * (j + 0.5)
                passed = panel.passed_of(perturb, controller)
                failed_seen |= not all(passed)
                out.append(_box(values, passed, x, box_w * 0.8, y, COLOURS[j % len(COLOURS)]))
    legend = [(COLOURS[j % len(COLOURS)], c, True) for j, c in enumerate(controllers)]
    if failed_seen:
        legend.append(("#333", "did not pass", False))
    for j, (colour, name, good) in enumerate(legend):  # below the axes, never on the data
        lx = x0 + 10 + 140 * j
        mark = _dot(lx, y1 + 34, colour) if good else _cross(lx, y1 + 34, colour)
        out.append(
            f'<g class="legend">{mark}<text x="{lx + 8}" y="{y1 + 38:.1f}" {FONT}>'
            f"{html.escape(name)}</text></g>"
        )
    return "\n".join(out)


def _dot(x: float, y: float, colour: str) -> str:
    return f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3" fill="{colour}"/>'


def _cross(x: float, y: float, colour: str, r: float = 3.5) -> str:
    """A cell that did not pass: an x, drawn as one path."""
    return (
        f'<path class="failed" d="M{x - r:.1f},{y - r:.1f}L{x + r:.1f},{y + r:.1f}'
        f'M{x - r:.1f},{y + r:.1f}L{x + r:.1f},{y - r:.1f}" stroke="{colour}" stroke-width="2"/>'
    )


def _box(
    values: Sequence[float],
    passed: Sequence[bool],
    x: float,
    w: float,
    to_y: Callable[[float], float],
    colour: str,
) -> str:
    b = box(values)
    left, right = x - w / 2, x + w / 2
    top, bottom = to_y(b.q3), to_y(b.q1)
    parts = [
        f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{to_y(b.high):.1f}" y2="{top:.1f}" '
        f'stroke="{colour}"/>',
        f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{bottom:.1f}" y2="{to_y(b.low):.1f}" '
        f'stroke="{colour}"/>',
        f'<rect x="{left:.1f}" y="{top:.1f}" width="{w:.1f}" height="{max(bottom - top, 0.5):.1f}" '
        f'fill="{colour}" fill-opacity="0.35" stroke="{colour}"/>',
        f'<line x1="{left:.1f}" x2="{right:.1f}" y1="{to_y(b.median):.1f}" '
        f'y2="{to_y(b.median):.1f}" stroke="{colour}" stroke-width="2"/>',
    ]
    for end in (b.low, b.high):
        parts.append(
            f'<line x1="{x - w / 4:.1f}" x2="{x + w / 4:.1f}" y1="{to_y(end):.1f}" '
            f'y2="{to_y(end):.1f}" stroke="{colour}"/>'
        )
    for k, (value, ok) in enumerate(zip(values, passed, strict=True)):  # spread (golden ratio)
        px = x + w * 0.375 * ((k * 0.618) % 1 - 0.5) * 2
        parts.append(_dot(px, to_y(value), colour) if ok else _cross(px, to_y(value), "#333"))
    return "".join(parts)
