"""The figures of a reproduction in the layout of the paper's Figs. 3-11 (per simulation:
displacement, tracking error, thrust) and 14-16 (experiments: displacement, tracking error), the
laws overlaid."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.record.run_data import Run
from bench.report.paper_claims import EXPERIMENTS, LAWS, SIMULATIONS, Cells
from bench.report.plots import COLOURS, figure, finish, save

LABELS = {
    "lugre": "with LuGre (eq. 10/16)",
    "baseline": "without LuGre (eq. 20)",
    "lugre-tuned": "lugre-tuned",
}
PAPER_FIGURES = {"sim1": "Figs. 3-5", "sim2": "Figs. 6-8", "sim3": "Figs. 9-11"}


def _overlay(
    ax: Any,
    runs: Sequence[tuple[str, Run]],
    key: str,
    ylabel: str,
    title: str,
    extra: Callable[[Any, Run], None] | None = None,
) -> None:
    for i, (law, run) in enumerate(runs):
        y = run.series[key]
        ax.plot(run.series["t_s"], y, color=COLOURS[i], label=LABELS.get(law, law), linewidth=1)
    if runs and extra is not None:
        extra(ax, runs[0][1])
    finish(ax, ylabel, title)


def _reference(ax: Any, run: Run) -> None:
    ax.plot(run.series["t_s"], run.series["reference_mm"], "k--", linewidth=1, label="desired x_1d")


def _bounds(ax: Any, run: Run) -> None:
    ax.plot(run.series["t_s"], run.series["thrust_max_kN"], "k:", linewidth=1, label="u_max")


def _runs(cells: Cells, scenario: str) -> list[tuple[str, Run]]:
    """The (law, run) pairs of ``scenario`` that gave a verdict, in the order of :data:`LAWS`."""
    return [(law, cells[(scenario, law)]) for law in LAWS if (scenario, law) in cells]


def _displacement(ax: Any, runs: Sequence[tuple[str, Run]], scenario: str) -> None:
    _overlay(ax, runs, "position_mm", "displacement (mm)", f"{scenario}: displacement", _reference)


def paper_figures(cells: Cells, out_dir: Path) -> list[tuple[str, str]]:
    """PNGs in the layout of the paper's Figs. 3-11 and 14-16."""
    out = []
    for s in SIMULATIONS:
        if not (runs := _runs(cells, s)):
            continue
        fig, axes = figure(3, 2.8)
        _displacement(axes[0], runs, s)
        _overlay(axes[1], runs, "error_mm", "tracking error (mm)", f"{s}: tracking error")
        _overlay(axes[2], runs, "thrust_kN", "thrust (kN)", f"{s}: thrust force", _bounds)
        out.append((f"{PAPER_FIGURES[s]}: simulation {s[-1]}", save(fig, out_dir, f"{s}.png")))
    for s, number in zip(EXPERIMENTS, ("14", "15"), strict=True):
        if not (runs := _runs(cells, s)):
            continue
        fig, axes = figure(1, 3.2)
        _displacement(axes[0], runs, s)
        name = save(fig, out_dir, f"{s}_displacement.png")
        out.append((f"Fig. {number}: displacement in experiment {s[-1]}", name))
    exp_runs = [(s, _runs(cells, s)) for s in EXPERIMENTS]
    if any(r for _, r in exp_runs):
        fig, axes = figure(2, 2.8)
        for ax, (s, runs) in zip(axes, exp_runs, strict=True):
            _overlay(ax, runs, "error_mm", "tracking error (mm)", f"{s}: tracking error")
            peak = max(
                (float(np.nanmax(np.abs(r.series["error_mm"]))) for _, r in runs), default=1.0
            )
            lim = 1.1 * peak if np.isfinite(peak) and peak > 0 else 1.0
            ax.set_ylim(-lim, lim)
        name = save(fig, out_dir, "experiments_error.png")
        out.append(("Fig. 16: tracking error of the experiments", name))
    return out
