"""``bench report``: an HTML page with PNG figures of one run, or of several overlaid.

Everything is plotted against the simulated time t_k = k T, so that a run in realtime and one in
lockstep look the same. The series come from the run's evidence (:func:`bench.export.load_series`:
the CAN log decoded with the project's codec), the verdict and the metrics from ``summary.json``.

Figures: displacement against the bench's reference; tracking error (the whole run, and zoomed
after settling with the 2 mm site tolerance and the scenario's thresholds drawn); thrust with its
bounds; pressures; the DUT's friction, load and bristle estimates against the emulator's truth;
speed. Matplotlib draws on its Agg canvas (no display, no pyplot state).
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.export import load_series, run_scenario_of
from bench.scenario import Scenario
from protocol.errors import ConfigError

SITE_TOLERANCE_MM = 2.0
SETTLE_BAND_MM = 0.5
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2")


@dataclass(frozen=True)
class Run:
    """One run folder, read: its summary, scenario and per-step series."""

    folder: Path
    summary: dict[str, Any]
    scenario: Scenario
    series: dict[str, np.ndarray]

    @property
    def label(self) -> str:
        return f"{self.summary.get('controller', '?')} / {self.scenario.name}"

    @property
    def outcome(self) -> str:
        return str(self.summary.get("outcome", self.summary.get("verdict", "?")))

    @property
    def reasons(self) -> list[str]:
        return [str(r) for r in self.summary.get("reasons", self.summary.get("failures", []))]

    @property
    def metrics(self) -> dict[str, Any]:
        m = self.summary.get("metrics", {})
        return dict(m) if isinstance(m, dict) else {}


def read_run(folder: Path | str) -> Run:
    """A run folder's summary, scenario and series.

    :raises ConfigError: not a run folder (no ``summary.json``, ``scenario.toml`` or ``can.log``).
    """
    folder = Path(folder)
    path = folder / "summary.json"
    if not path.is_file():
        raise ConfigError(f"{folder}: not a run folder (no summary.json)")
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{path}: cannot read: {err}") from err
    if not isinstance(summary, dict):
        raise ConfigError(f"{path}: expected a JSON object")
    return Run(folder, summary, run_scenario_of(folder), load_series(folder))


# ---- figures --------------------------------------------------------------------------------


def _figure(rows: int, height: float = 2.6) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, height * rows), layout="constrained")
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    return fig, axes


def _plot(ax: Any, run: Run, key: str, colour: str, label: str, **kw: Any) -> bool:
    y = run.series.get(key)
    if y is None or not np.isfinite(y).any():
        return False
    seen = np.isfinite(y)  # a series sampled every N steps (--diag-every) joins its samples
    ax.plot(run.series["t_s"][seen], y[seen], color=colour, label=label, **kw)
    return True


def _finish(ax: Any, ylabel: str, title: str | None = None) -> None:
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title, fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")


def settle_time_s(run: Run) -> float | None:
    """The summary's settle time, else the first time after which |e| < 0.5 mm for good."""
    value = run.metrics.get("settle_time_s")
    if isinstance(value, int | float):
        return float(value)
    e = np.abs(run.series["error_mm"])
    ok = np.isfinite(e)
    outside = np.flatnonzero(ok & (e >= SETTLE_BAND_MM))
    if not ok.any() or (outside.size and outside[-1] + 1 >= e.size):
        return None
    return float(run.series["t_s"][outside[-1] + 1]) if outside.size else 0.0


def fig_displacement(runs: Sequence[Run], ax: Any) -> None:
    for i, run in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        _plot(ax, run, "position_mm", c, f"{run.label}: encoder")
    ref = runs[0]
    _plot(ax, ref, "reference_mm", "black", "reference r(t)", linestyle="--", linewidth=1)
    _finish(ax, "displacement (mm)", "displacement against the bench's reference")


def fig_error(runs: Sequence[Run], ax: Any, zoom: bool) -> None:
    settle: list[float] = []
    for i, run in enumerate(runs):
        _plot(ax, run, "error_mm", COLOURS[i % len(COLOURS)], run.label, linewidth=1)
        s = settle_time_s(run)
        if s is not None:
            settle.append(s)
    if not zoom:
        _finish(ax, "error (mm)", "tracking error e = encoder - r(t)")
        return
    start = min(settle) if settle else 0.0
    t_end = max(float(r.series["t_s"][-1]) for r in runs) if runs else 1.0
    ax.set_xlim(start, max(t_end, start + 1e-3))
    lines = {"site tolerance 2 mm": SITE_TOLERANCE_MM, "settle band 0.5 mm": SETTLE_BAND_MM}
    expect = runs[0].scenario.expect
    for name, value in (
        ("final_error_mm_max", expect.final_error_mm_max),
        ("max_error_after_settle_mm_max", expect.max_error_after_settle_mm_max),
        ("rms_error_mm_max", expect.rms_error_mm_max),
    ):
        if value is not None:
            lines[f"{name} = {value} mm"] = float(value)
    styles = ("-", "--", ":", "-.", (0, (5, 1)))
    for j, (name, value) in enumerate(lines.items()):
        ls = styles[j % len(styles)]
        ax.axhline(value, color="grey", linestyle=ls, linewidth=1, label=name)
        ax.axhline(-value, color="grey", linestyle=ls, linewidth=1)
    after = [np.abs(r.series["error_mm"][r.series["t_s"] >= start]) for r in runs]
    peak = max((float(np.nanmax(a)) for a in after if np.isfinite(a).any()), default=1.0)
    lim = max(min(peak * 1.2, 2.5 * SITE_TOLERANCE_MM), 0.01)
    ax.set_ylim(-lim, lim)
    _finish(ax, "error (mm)", f"tracking error after settling (from {start:.2f} s)")


def fig_thrust(runs: Sequence[Run], ax: Any) -> None:
    for i, run in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        _plot(ax, run, "thrust_kN", c, f"{run.label}: commanded (ThrustCmd)", linewidth=1)
    for run in runs[:1]:
        _plot(ax, run, "thrust_max_kN", "black", "bounds of Assumption 1", linestyle=":")
        _plot(ax, run, "thrust_min_kN", "black", "", linestyle=":")
    _finish(ax, "thrust (kN)", "thrust with its bounds")


def fig_pressures(runs: Sequence[Run], axes: Sequence[Any]) -> None:
    for i, run in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        _plot(axes[0], run, "thrust_pressure_MPa", c, f"{run.label}: set-point", linewidth=1)
        _plot(
            axes[0], run, "thrust_gauge_MPa", c, f"{run.label}: gauge", linestyle="--", linewidth=1
        )
        _plot(axes[1], run, "load_gauge_MPa", c, f"{run.label}: load gauge", linewidth=1)
    _finish(axes[0], "thrust pressure (MPa)", "pressures")
    _finish(axes[1], "load pressure (MPa)")


def fig_estimates(runs: Sequence[Run], axes: Sequence[Any]) -> None:
    pairs = (
        ("dut_load_estimate_kN", "truth_load_kN", "load (kN)"),
        ("dut_friction_estimate_kN", "truth_friction_kN", "friction (kN)"),
        ("dut_bristle_estimate_um", "truth_bristle_um", "bristle z (um)"),
    )
    for ax, (est, truth, unit) in zip(axes, pairs, strict=True):
        for i, run in enumerate(runs):
            c = COLOURS[i % len(COLOURS)]
            _plot(ax, run, est, c, f"{run.label}: estimate", linewidth=1)
            _plot(
                ax,
                run,
                truth,
                c,
                f"{run.label}: emulator truth",
                linestyle="--",
                linewidth=1,
                alpha=0.8,
            )
        _finish(ax, unit)
    axes[0].set_title("the DUT's estimates against the emulator's truth", fontsize=10)


def fig_speed(runs: Sequence[Run], ax: Any) -> None:
    for i, run in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        _plot(ax, run, "truth_velocity_mm_per_s", c, f"{run.label}: true", linewidth=1)
        _plot(
            ax,
            run,
            "dut_velocity_estimate_mm_per_s",
            c,
            f"{run.label}: DUT estimate",
            linestyle=":",
            linewidth=0.8,
        )
    _plot(
        ax,
        runs[0],
        "desired_speed_mm_per_s",
        "black",
        "operator set-point",
        linestyle="--",
        linewidth=1,
    )
    _finish(ax, "speed (mm/s)", "speed")


def _save(fig: Any, out_dir: Path, name: str) -> str:
    for ax in fig.axes:
        ax.set_xlabel("simulated time t (s)")
    fig.savefig(out_dir / name, dpi=90)
    return name


def write_figures(runs: Sequence[Run], out_dir: Path, prefix: str = "") -> list[tuple[str, str]]:
    """The standard figures of ``runs`` as PNGs in ``out_dir``: [(title, file name)]."""
    out: list[tuple[str, str]] = []
    fig, (ax,) = _figure(1, 3.4)
    fig_displacement(runs, ax)
    out.append(("Displacement", _save(fig, out_dir, f"{prefix}displacement.png")))
    fig, axes = _figure(2, 3.0)
    fig_error(runs, axes[0], zoom=False)
    fig_error(runs, axes[1], zoom=True)
    out.append(("Tracking error", _save(fig, out_dir, f"{prefix}error.png")))
    fig, (ax,) = _figure(1, 3.2)
    fig_thrust(runs, ax)
    out.append(("Thrust", _save(fig, out_dir, f"{prefix}thrust.png")))
    fig, axes = _figure(2, 2.4)
    fig_pressures(runs, axes)
    out.append(("Pressures", _save(fig, out_dir, f"{prefix}pressures.png")))
    fig, axes = _figure(3, 2.3)
    fig_estimates(runs, axes)
    out.append(("Estimates against the truth", _save(fig, out_dir, f"{prefix}estimates.png")))
    fig, (ax,) = _figure(1, 3.0)
    fig_speed(runs, ax)
    out.append(("Speed", _save(fig, out_dir, f"{prefix}speed.png")))
    return out


# ---- HTML -----------------------------------------------------------------------------------

STYLE = """body{font-family:sans-serif;max-width:1100px;margin:1em auto;color:#222}
table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;
font-size:13px;text-align:left}th{background:#f3f3f3}.pass{color:#080}.fail{color:#b00}
.error,.config-error{color:#a60}img{max-width:100%}"""


def esc(value: object) -> str:
    return html.escape(str(value))


def fmt(value: object) -> str:
    """A metric as text: numbers to 4 significant digits, None as an em dash."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def table(header: Sequence[str], rows: Sequence[Sequence[object]], raw: bool = False) -> str:
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{c if raw else esc(c)}</td>" for c in row) + "</tr>" for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def scenario_rows(s: Scenario) -> list[tuple[str, str]]:
    speeds = ", ".join(f"{c.mm_per_s:g} mm/s from {c.at_s:g} s" for c in s.speeds)
    loads = ", ".join(
        f"{c.force_kN:g} kN "
        + (f"from {c.at_s:g} s" if c.at_s is not None else f"from {c.from_mm:g} mm")
        + (f" (ramp {c.ramp_s:g} s)" if c.ramp_s else "")
        for c in s.loads
    )
    expect = (
        ", ".join(
            f"{k} = {v}" for k, v in vars(s.expect).items() if v is not None and v is not False
        )
        or "(defaults)"
    )
    return [
        ("name", s.name),
        ("description", s.description),
        ("rig", s.rig),
        ("duration", f"{s.duration_s:g} s"),
        ("period", f"{s.period_s * 1e3:g} ms"),
        ("start", f"{s.start_position_mm:g} mm"),
        ("reference", f"from {s.trajectory_start_mm:g} mm: {speeds}"),
        ("load", loads or "none"),
        ("expect", expect),
    ]


def runs_html(runs: Sequence[Run]) -> str:
    """Verdict, metrics and scenario tables of ``runs``."""
    verdicts = [
        (
            esc(r.label),
            f'<span class="{esc(r.outcome)}">{esc(r.outcome)}</span>',
            esc("; ".join(r.reasons) or "—"),
            esc(r.summary.get("bus", "?")),
            esc(r.summary.get("mode", "?")),
            esc(r.summary.get("seed", "?")),
            esc(r.folder.name),
        )
        for r in runs
    ]
    parts = [
        "<h2>Verdict</h2>",
        table(["run", "outcome", "reasons", "bus", "mode", "seed", "folder"], verdicts, raw=True),
    ]
    names: list[str] = []
    for r in runs:
        names += [k for k in r.metrics if k not in names]
    parts.append("<h2>Metrics</h2>")
    parts.append(
        table(
            ["metric", *[r.label for r in runs]],
            [[n, *[fmt(r.metrics.get(n)) for r in runs]] for n in names],
        )
    )
    seen: set[str] = set()
    for r in runs:
        key = r.scenario.to_toml()
        if key in seen:
            continue
        seen.add(key)
        parts.append(f"<h2>Scenario {esc(r.scenario.name)}</h2>")
        parts.append(table(["key", "value"], scenario_rows(r.scenario)))
    return "\n".join(parts)


def page(title: str, body: str) -> str:
    return (
        f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>{esc(title)}</title>'
        f"<style>{STYLE}</style></head><body><h1>{esc(title)}</h1>\n{body}\n</body></html>\n"
    )


def figures_html(figures: Sequence[tuple[str, str]]) -> str:
    return "\n".join(
        f'<h2>{esc(t)}</h2><img src="{esc(name)}" alt="{esc(t)}">' for t, name in figures
    )


def write_report(run_dirs: Sequence[Path], out_dir: Path) -> Path:
    """The report of ``run_dirs`` (overlaid when several) in ``out_dir``; returns the HTML path.

    :raises ConfigError: no run given, or a folder that is not a run folder.
    """
    if not run_dirs:
        raise ConfigError("bench report: give at least one run folder")
    runs = [read_run(d) for d in run_dirs]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    single = len(runs) == 1 and out_dir.resolve() == runs[0].folder.resolve()
    prefix = "report_" if single else ""
    figures = write_figures(runs, out_dir, prefix)
    title = "Run " + runs[0].label if len(runs) == 1 else f"{len(runs)} runs overlaid"
    path = out_dir / "report.html"
    path.write_text(page(title, runs_html(runs) + "\n" + figures_html(figures)), encoding="utf-8")
    return path


def write_report_safely(folder: Path) -> Path | None:
    """``bench run``'s report into its folder; a failure is one line on stderr, never the run's
    outcome (the run's evidence is already on disk)."""
    import sys

    try:
        return write_report([folder], folder)
    except Exception as err:  # the report must never change the verdict
        print(f"bench: warning: no report.html: {type(err).__name__}: {err}", file=sys.stderr)
        return None


def add_cli(sub: Any) -> None:
    """``bench report RUN [RUN ...] [-o DIR]``."""
    p = sub.add_parser(
        "report",
        help="HTML + PNG report of one run or several overlaid",
        description="Write report.html and PNG figures of RUN (several: overlaid) "
        "against simulated time.",
    )
    p.add_argument("runs", nargs="+", type=Path, help="run folders")
    p.add_argument(
        "-o",
        "--out",
        type=Path,
        help="output folder (default: the run folder for one run, else report/)",
    )
    p.set_defaults(func=_do_report)


def _do_report(args: Any) -> int:
    out = args.out or (args.runs[0] if len(args.runs) == 1 else Path("report"))
    path = write_report(args.runs, out)
    print(f"report: {path}")
    return 0
