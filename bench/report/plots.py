"""The report's figures: PNGs of one run or several overlaid, against the simulated time.

Everything is plotted against t_k = k T, so that a run in realtime and one in lockstep look the
same. The figures that explain a verdict come first: the tracking error against its bands (the
whole run, and zoomed after settling with the settle band, the 2 mm site tolerance and the
scenario's thresholds that fall inside the axis), then the thrust against its bounds with the
time at a bound shaded; then displacement against the bench's reference, pressures, the DUT's
friction, load and bristle estimates against the emulator's truth, and speed. Legends sit right
of the axes, never on the data; units are SI symbols. Matplotlib draws on its Agg canvas (no
display, no pyplot state).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.record.run_data import Run
from bench.scenario.metric_info import EXPECT_LIMITS, info
from bench.scenario.settling import SETTLE_BAND_MM, SITE_TOLERANCE_MM, settle_index

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2")


WIDTH_IN = 12.0
DPI = 90
# the margins, in inches, around the axes: the y label and its ticks on the left, the legend on
# the right, the title on top, the x label and its ticks below, both between two rows
LEFT_IN, RIGHT_IN, TOP_IN, BOTTOM_IN, GAP_IN = 0.9, 2.7, 0.35, 0.55, 0.75


def figure(rows: int, height: float = 2.6) -> Any:
    """A figure of ``rows`` axes one above the other, ``height`` inches each (margins included).

    The margins are fixed in inches: a layout engine measures every label at each save, which
    was 40 % of the figures' time, for the same look."""
    from matplotlib.figure import Figure

    total_in = height * rows
    fig = Figure(figsize=(WIDTH_IN, total_in))
    axes_in = (total_in - TOP_IN - BOTTOM_IN - (rows - 1) * GAP_IN) / rows
    fig.subplots_adjust(
        left=LEFT_IN / WIDTH_IN,
        right=1.0 - RIGHT_IN / WIDTH_IN,
        top=1.0 - TOP_IN / total_in,
        bottom=BOTTOM_IN / total_in,
        hspace=GAP_IN / axes_in,
    )
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    return fig, axes


def plot(ax: Any, run: Run, key: str, colour: str, label: str, **kw: Any) -> bool:
    y = run.series.get(key)
    if y is None or not np.isfinite(y).any():
        return False
    seen = np.isfinite(y)  # a series sampled every N steps (--diag-every) joins its samples
    ax.plot(run.series["t_s"][seen], y[seen], color=colour, label=label, **kw)
    return True


def finish(ax: Any, ylabel: str, title: str | None = None) -> None:
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title, fontsize=10)
    if ax.get_legend_handles_labels()[0]:  # right of the axes: never on the data
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def settle_time_s(run: Run) -> float | None:
    """The summary's settle time, else the rule of settling
    (:func:`bench.scenario.settling.settle_index`) applied to the series; None: never settled."""
    if "settle_time_s" in run.metrics:
        value = run.metrics["settle_time_s"]
        return float(value) if isinstance(value, int | float) else None
    t, e = run.series["t_s"], run.series["error_mm"]
    idx = settle_index(t, e, SETTLE_BAND_MM, run.scenario.expect.settle_dwell_s)
    return None if idx is None else float(t[np.isfinite(e)][idx])


def worst_after_first_settle(run: Run) -> tuple[float, float] | None:
    """``(t, e)`` of the largest |e| after |e| first came inside the settle band (None: never
    inside)."""
    t, e = run.series["t_s"], run.series["error_mm"]
    ok = np.isfinite(e)
    t, e = t[ok], e[ok]
    inside = np.flatnonzero(np.abs(e) < SETTLE_BAND_MM)
    if inside.size == 0:
        return None
    k = int(inside[0] + np.argmax(np.abs(e[inside[0] :])))
    return float(t[k]), float(e[k])


def fig_displacement(runs: Sequence[Run], ax: Any) -> None:
    for i, run in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        plot(ax, run, "position_mm", c, f"{run.label}: encoder")
    ref = runs[0]
    plot(ax, ref, "reference_mm", "black", "reference r(t)", linestyle="--", linewidth=1)
    finish(ax, "displacement (mm)", "displacement against the bench's reference")


def fig_error(runs: Sequence[Run], ax: Any, zoom: bool) -> None:
    settled: dict[str, float] = {}
    for i, run in enumerate(runs):
        plot(ax, run, "error_mm", COLOURS[i % len(COLOURS)], run.label, linewidth=1)
        s = settle_time_s(run)
        if s is not None:
            settled[run.label] = s
    if not zoom:
        for value, style, name in (
            (SITE_TOLERANCE_MM, "-", f"site tolerance ±{SITE_TOLERANCE_MM:g} mm"),
            (SETTLE_BAND_MM, "--", f"settle band ±{SETTLE_BAND_MM:g} mm"),
        ):
            ax.axhline(value, color="grey", linestyle=style, linewidth=0.8, label=name)
            ax.axhline(-value, color="grey", linestyle=style, linewidth=0.8)
        for i, run in enumerate(runs):
            c = COLOURS[i % len(COLOURS)]
            worst = worst_after_first_settle(run)
            if worst is not None:  # the point the 2 mm site tolerance is judged on
                t_w, e_w = worst
                ax.plot(
                    [t_w],
                    [e_w],
                    "o",
                    color=c,
                    markersize=6,
                    fillstyle="none",
                    label=f"{run.label}: worst |e| {abs(e_w):.3g} mm",
                )
            if run.label in settled:
                ax.axvline(
                    settled[run.label],
                    color=c,
                    linestyle=":",
                    linewidth=1,
                    label=f"{run.label}: settled {settled[run.label]:.2f} s",
                )
        finish(ax, "error e (mm)", "tracking error e = encoder - r(t), the whole run")
        return
    start = min(settled.values()) if settled else 0.0
    t_end = max(float(r.series["t_s"][-1]) for r in runs) if runs else 1.0
    ax.set_xlim(start, max(t_end, start + 1e-3))
    after = [np.abs(r.series["error_mm"][r.series["t_s"] >= start]) for r in runs]
    peak = max((float(np.nanmax(a)) for a in after if np.isfinite(a).any()), default=1.0)
    lines = {
        f"settle band ±{SETTLE_BAND_MM:g} mm": SETTLE_BAND_MM,
        f"site tolerance ±{SITE_TOLERANCE_MM:g} mm": SITE_TOLERANCE_MM,
    }
    expect = runs[0].scenario.expect
    for name, key in EXPECT_LIMITS:  # the scenario's limits on |e| (in mm)
        limit = getattr(expect, key)
        if limit is not None and info(name).unit == "mm":
            lines[f"{info(name).label} limit {limit:g} mm"] = float(limit)
    # the axis shows the data and the tightest band; a band beyond it is not drawn or listed
    lim = max(min(peak, 2.5 * SITE_TOLERANCE_MM), min(lines.values())) * 1.15
    styles = ("--", "-", ":", "-.", (0, (5, 1)))
    for j, (name, value) in enumerate(sorted(lines.items(), key=lambda kv: kv[1])):
        if value > lim:
            continue
        ls = styles[j % len(styles)]
        ax.axhline(value, color="grey", linestyle=ls, linewidth=1, label=name)
        ax.axhline(-value, color="grey", linestyle=ls, linewidth=1)
    ax.set_ylim(-lim, lim)
    never = [r.label for r in runs if r.label not in settled]
    if not settled:
        title = "tracking error against its bands (never settled)"
    elif len(runs) == 1:
        title = f"tracking error after settling (settled at {start:.2f} s)"
    else:
        title = f"tracking error from {start:.2f} s, when the first run settled"
        if never:
            title += f" ({', '.join(never)} never settled)"
    finish(ax, "error e (mm)", title)


def fig_thrust(runs: Sequence[Run], ax: Any) -> None:
    for i, run in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        plot(ax, run, "thrust_kN", c, f"{run.label}: commanded (ThrustCmd)", linewidth=1)
    for run in runs[:1]:
        plot(ax, run, "thrust_max_kN", "black", "bounds of Assumption 1", linestyle=":")
        plot(ax, run, "thrust_min_kN", "black", "", linestyle=":")
        sat = run.series.get("saturation")
        if sat is not None and np.nansum(np.abs(sat)) > 0:
            at_bound = np.nan_to_num(sat) != 0
            ax.fill_between(
                run.series["t_s"],
                0,
                1,
                where=at_bound,
                transform=ax.get_xaxis_transform(),
                color="#ff7f0e",
                alpha=0.15,
                linewidth=0,
                label=f"{run.label}: at a bound",
            )
    finish(ax, "thrust F (kN)", "thrust against its bounds")


def fig_pressures(runs: Sequence[Run], axes: Sequence[Any]) -> None:
    for i, run in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        plot(axes[0], run, "thrust_pressure_MPa", c, f"{run.label}: set-point", linewidth=1)
        plot(
            axes[0], run, "thrust_gauge_MPa", c, f"{run.label}: gauge", linestyle="--", linewidth=1
        )
        plot(axes[1], run, "load_gauge_MPa", c, f"{run.label}: load gauge", linewidth=1)
    finish(axes[0], "thrust pressure (MPa)", "pressures")
    finish(axes[1], "load pressure (MPa)")


def fig_estimates(runs: Sequence[Run], axes: Sequence[Any]) -> None:
    pairs = (
        ("dut_load_estimate_kN", "truth_load_kN", "load (kN)"),
        ("dut_friction_estimate_kN", "truth_friction_kN", "friction (kN)"),
        ("dut_bristle_estimate_um", "truth_bristle_um", "bristle z (µm)"),
    )
    for ax, (est, truth, unit) in zip(axes, pairs, strict=True):
        for i, run in enumerate(runs):
            c = COLOURS[i % len(COLOURS)]
            plot(ax, run, est, c, f"{run.label}: estimate", linewidth=1)
            plot(
                ax,
                run,
                truth,
                c,
                f"{run.label}: emulator truth",
                linestyle="--",
                linewidth=1,
                alpha=0.8,
            )
        finish(ax, unit)
    axes[0].set_title("the DUT's estimates against the emulator's truth", fontsize=10)


def fig_speed(runs: Sequence[Run], ax: Any) -> None:
    for i, run in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        plot(ax, run, "truth_velocity_mm_per_s", c, f"{run.label}: true", linewidth=1)
        plot(
            ax,
            run,
            "dut_velocity_estimate_mm_per_s",
            c,
            f"{run.label}: DUT estimate",
            linestyle=":",
            linewidth=0.8,
        )
    plot(
        ax,
        runs[0],
        "desired_speed_mm_per_s",
        "black",
        "operator set-point",
        linestyle="--",
        linewidth=1,
    )
    finish(ax, "speed (mm/s)", "speed")


def save(fig: Any, out_dir: Path, name: str) -> str:
    for ax in fig.axes:
        ax.set_xlabel("simulated time t (s)")
    fit_legends(fig)
    fig.savefig(out_dir / name, dpi=DPI)
    return name


def fit_legends(fig: Any) -> None:
    """Widen ``fig`` on the right until every legend (right of its axes) lies inside it; the
    axes keep their place and size in inches. A long run label (a controller ``module:Class``)
    would otherwise be cut at the figure's edge."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    if not legends:
        return
    fig.set_dpi(DPI)
    renderer = FigureCanvasAgg(fig).get_renderer()
    right_px = max(legend.get_window_extent(renderer).x1 for legend in legends)
    width_in, height_in = fig.get_size_inches()
    over_in = (right_px - fig.bbox.x1) / DPI
    if over_in <= 0:
        return
    grown_in = width_in + over_in + 0.1
    fig.set_size_inches(grown_in, height_in)
    fig.subplots_adjust(left=LEFT_IN / grown_in, right=(width_in - RIGHT_IN) / grown_in)


def write_figures(runs: Sequence[Run], out_dir: Path, prefix: str = "") -> list[tuple[str, str]]:
    """The standard figures of ``runs`` as PNGs in ``out_dir``: [(title, file name)], those that
    explain a verdict (error, thrust) first."""
    out: list[tuple[str, str]] = []
    fig, axes = figure(2, 3.0)
    fig_error(runs, axes[0], zoom=False)
    fig_error(runs, axes[1], zoom=True)
    out.append(("Tracking error against its bands", save(fig, out_dir, f"{prefix}error.png")))
    fig, (ax,) = figure(1, 3.2)
    fig_thrust(runs, ax)
    out.append(("Thrust against its bounds", save(fig, out_dir, f"{prefix}thrust.png")))
    fig, (ax,) = figure(1, 3.4)
    fig_displacement(runs, ax)
    out.append(("Displacement", save(fig, out_dir, f"{prefix}displacement.png")))
    fig, axes = figure(2, 2.4)
    fig_pressures(runs, axes)
    out.append(("Pressures", save(fig, out_dir, f"{prefix}pressures.png")))
    fig, axes = figure(3, 2.3)
    fig_estimates(runs, axes)
    out.append(("Estimates against the truth", save(fig, out_dir, f"{prefix}estimates.png")))
    fig, (ax,) = figure(1, 3.0)
    fig_speed(runs, ax)
    out.append(("Speed", save(fig, out_dir, f"{prefix}speed.png")))
    return out
