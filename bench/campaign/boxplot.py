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
from collections.abc import Callable, Sequence
from dataclasses import dataclass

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
    """One scenario's values: ``values[perturbation][controller]`` (empty lists allowed)."""

    title: str
    values: dict[str, dict[str, list[float]]]


def svg(metric: str, panels: Sequence[Panel], controllers: Sequence[str]) -> str:
    """The SVG document of ``panels`` (one under the other), boxes coloured by controller."""
    perturbs = list(panels[0].values) if panels else []
    boxes = len(perturbs) * len(controllers)
    plot_w = max(MIN_WIDTH_PX - LEFT_PX - RIGHT_PX, GROUP_WIDTH_PX * boxes)
    width = LEFT_PX + plot_w + RIGHT_PX
    panel_h = TOP_PX + PANEL_HEIGHT_PX + BOTTOM_PX
    height = panel_h * len(panels)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" role="img" aria-label="{html.escape(metric)}">',
        f'<rect width="{width}" height="{height}" fill="white"/>',
    ]
    for index, panel in enumerate(panels):
        parts.append(_panel(metric, panel, controllers, index * panel_h, plot_w))
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def _panel(metric: str, panel: Panel, controllers: Sequence[str], top: float, plot_w: float) -> str:
    perturbs = list(panel.values)
    every = [v for by_c in panel.values.values() for vs in by_c.values() for v in vs]
    ticks = nice_ticks(min(every), max(every)) if every else []
    lo, hi = (ticks[0], ticks[-1]) if len(ticks) > 1 else (0.0, 1.0)
    y0, y1 = top + TOP_PX, top + TOP_PX + PANEL_HEIGHT_PX

    def y(value: float) -> float:
        return y1 - (value - lo) / (hi - lo) * (y1 - y0)

    x0 = LEFT_PX
    group_w = plot_w / max(1, len(perturbs))
    box_w = group_w * 0.8 / max(1, len(controllers))
    out = [
        f'<text x="{x0 + plot_w / 2:.1f}" y="{top + 17:.1f}" text-anchor="middle" '
        f"{TITLE_FONT}>{html.escape(panel.title)}: {html.escape(metric)} per perturbation "
        "and controller</text>",
        f'<rect x="{x0}" y="{y0:.1f}" width="{plot_w:.1f}" height="{PANEL_HEIGHT_PX}" '
        'fill="none" stroke="#333"/>',
    ]
    for tick in ticks:
        out.append(
            f'<line x1="{x0}" x2="{x0 + plot_w:.1f}" y1="{y(tick):.1f}" y2="{y(tick):.1f}" '
            f'stroke="#ddd"/><text x="{x0 - 5}" y="{y(tick) + 4:.1f}" text-anchor="end" '
            f"{FONT}>{_label(tick)}</text>"
        )
    out.append(
        f'<text transform="translate(14,{(y0 + y1) / 2:.1f}) rotate(-90)" text-anchor="middle" '
        f"{FONT}>{html.escape(metric)}</text>"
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
                out.append(_box(values, x, box_w * 0.8, y, COLOURS[j % len(COLOURS)]))
    for j, controller in enumerate(controllers):  # the legend, along the bottom
        colour = COLOURS[j % len(COLOURS)]
        lx = x0 + 10 + 140 * j
        out.append(
            f'<circle cx="{lx}" cy="{y1 + 34:.1f}" r="4" fill="{colour}"/>'
            f'<text x="{lx + 8}" y="{y1 + 38:.1f}" {FONT}>{html.escape(controller)}</text>'
        )
    return "\n".join(out)


def _box(
    values: Sequence[float], x: float, w: float, to_y: Callable[[float], float], colour: str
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
    for k, value in enumerate(values):  # every run, spread across the box (golden ratio)
        px = x + w * 0.375 * ((k * 0.618) % 1 - 0.5) * 2
        parts.append(f'<circle cx="{px:.1f}" cy="{to_y(value):.1f}" r="2.2" fill="{colour}"/>')
    return "".join(parts)
