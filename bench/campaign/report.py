"""The campaign report: ``report.html`` with the pass-rate matrix, metric distributions per
controller and perturbation (SVG box plots, :mod:`bench.campaign.boxplot`), the worst runs and
every cell.

Each run is linked to its own ``report.html`` when the run left one, else to its
``summary.json``; this page does not redo the report of a single run.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bench.campaign.boxplot import Panel, svg
from bench.campaign.file import Campaign
from bench.campaign.results import FIXED_COLUMNS, NOT_RUN, Row

WORST = 10
FIGURE_METRICS = ("final_error_mm", "max_error_mm", "settle_time_s", "peak_thrust_kN")
FIGURES = "figures"
_SEVERITY = {"error": 3, "config-error": 3, "fail": 2, "pass": 0}
# the metric that ranks runs of equal outcome, first one present
_RANK_BY = ("max_error_mm", "final_error_mm", "rms_error_mm")
_CSS = """body{font-family:sans-serif;margin:2em;max-width:80em}table{border-collapse:collapse;
margin:1em 0}td,th{border:1px solid #bbb;padding:.25em .6em;text-align:right}th{background:#eee}
td.l,th.l{text-align:left}.pass{color:#1a7f37}.fail{color:#b35900}.error,.config-error{
color:#c00}img{max-width:100%;border:1px solid #ddd;margin:.5em 0}"""


def metric_names(rows: Sequence[Row]) -> list[str]:
    """Metric columns with at least one finite value, in order of first appearance."""
    names: dict[str, None] = {}
    for row in rows:
        for key, value in row.items():
            if key in FIXED_COLUMNS or key.startswith("factor.") or key in names:
                continue
            if isinstance(value, int | float) and math.isfinite(value):
                names[key] = None
    return list(names)


def _run_link(out: Path, row: Row) -> str:
    folder = out / str(row["run_folder"])
    for name in ("report.html", "summary.json", "cell.json"):
        if (folder / name).is_file():
            return f"{row['run_folder']}/{name}"
    return str(row["run_folder"])


def _rank(row: Row) -> tuple[int, float]:
    value = next((row.get(m) for m in _RANK_BY if row.get(m) is not None), None)
    return _SEVERITY.get(str(row["outcome"]), 3), float(value) if value is not None else math.inf


def worst_runs(rows: Sequence[Row], n: int = WORST) -> list[Row]:
    """Could not run first, then failed, then the largest error; none when every cell passed
    (then no run is worse than its limits, and the table of every cell ranks them)."""
    if all(r["outcome"] == "pass" for r in rows):
        return []
    return sorted(rows, key=_rank, reverse=True)[:n]


def evidence_cells(rows: Sequence[Row], out: Path) -> list[Row]:
    """The cells whose evidence (``run.rrd``, ``report.html``) is made after the cells: every
    one that did not pass, and the worst, each with a run folder holding a ``can.log``."""
    chosen = {str(r["cell"]): r for r in rows if r["outcome"] != "pass"}
    chosen.update((str(r["cell"]), r) for r in worst_runs(rows))
    return [
        r
        for r in chosen.values()
        if (out / str(r["run_folder"]) / "can.log").is_file()
        and not (out / str(r["run_folder"]) / "report.html").is_file()
    ]


def _pass_matrix(rows: Sequence[Row], campaign: Campaign) -> str:
    controllers = list(dict.fromkeys(str(r["controller"]) for r in rows))
    groups = list(dict.fromkeys((str(r["scenario"]), str(r["perturb"])) for r in rows))
    head = "".join(f"<th>{html.escape(c)}</th>" for c in controllers)
    body = []
    for scenario, perturb in groups:
        cells = []
        for controller in controllers:
            sel = [
                r
                for r in rows
                if (r["scenario"], r["perturb"], r["controller"]) == (scenario, perturb, controller)
            ]
            passed = sum(r["outcome"] == "pass" for r in sel)
            not_run = sum(r["outcome"] in NOT_RUN for r in sel)
            share = passed / len(sel) if sel else 0.0
            shade = f"hsl({int(120 * share)},60%,85%)"
            extra = f" ({not_run} could not run)" if not_run else ""
            cells.append(
                f'<td style="background:{shade}">{passed}/{len(sel)} {100 * share:.0f}%{extra}</td>'
            )
        body.append(
            f'<tr><td class="l">{html.escape(scenario)}</td><td class="l">'
            f"{html.escape(perturb)}</td>{''.join(cells)}</tr>"
        )
    return (
        f'<table><tr><th class="l">scenario</th><th class="l">perturbation</th>{head}'
        f"</tr>{''.join(body)}</table>"
    )


def _values(rows: Sequence[Row], metric: str, **where: str) -> list[float]:
    return [
        float(r[metric])
        for r in rows
        if all(r[key] == value for key, value in where.items())
        and isinstance(r.get(metric), int | float)
        and math.isfinite(r[metric])
    ]


def figure_metrics(rows: Sequence[Row]) -> list[str]:
    """The metrics that get a distribution plot: the verdict's main ones, when they vary (every
    metric is in the tables)."""
    present = set(metric_names(rows))
    return [m for m in FIGURE_METRICS if m in present and varies(rows, m)]


def varies(rows: Sequence[Row], metric: str) -> bool:
    """True when ``metric`` takes more than one value (a constant one gets no plot of noise)."""
    values = _values(rows, metric)
    return len(values) > 1 and max(values) - min(values) > 1e-9 * max(1.0, abs(max(values)))


def figure_svg(rows: Sequence[Row], metric: str) -> str | None:
    """Box plots of ``metric`` per perturbation (groups) and controller (boxes, points on top),
    one panel per scenario (scenarios differ in scale), as an SVG document; None when no run
    has the metric."""
    scenarios = [
        s
        for s in dict.fromkeys(str(r["scenario"]) for r in rows)
        if _values(rows, metric, scenario=s)
    ]
    if not scenarios:
        return None
    perturbs = list(dict.fromkeys(str(r["perturb"]) for r in rows))
    controllers = list(dict.fromkeys(str(r["controller"]) for r in rows))
    panels = [
        Panel(
            scenario,
            {
                p: {
                    c: _values(rows, metric, scenario=scenario, perturb=p, controller=c)
                    for c in controllers
                }
                for p in perturbs
            },
        )
        for scenario in scenarios
    ]
    return svg(metric, panels, controllers)


def _row_table(rows: Sequence[Row], out: Path, metrics: Sequence[str]) -> str:
    head = "".join(f"<th>{html.escape(m)}</th>" for m in metrics)
    lines = []
    for row in rows:
        outcome = html.escape(str(row["outcome"]))
        values = "".join(f"<td>{_fmt(row.get(m))}</td>" for m in metrics)
        lines.append(
            f'<tr><td class="l"><a href="{html.escape(_run_link(out, row))}">'
            f'{html.escape(str(row["cell"]))}</a></td><td class="l {outcome}">{outcome}</td>'
            f'{values}<td class="l">{html.escape(str(row.get("reasons") or ""))}</td></tr>'
        )
    return (
        f'<table><tr><th class="l">cell</th><th class="l">outcome</th>{head}'
        f'<th class="l">reasons</th></tr>{"".join(lines)}</table>'
    )


def _fmt(value: Any) -> str:
    if isinstance(value, int | float) and math.isfinite(value):
        return f"{value:.4g}"
    return ""


def _ran(info: Mapping[str, Any]) -> str:
    """How the cells ran: now, and (resumed) earlier."""
    where = html.escape(str(info["scheduler"]))
    now = f"{info['ran']} cells ran on {where} in {info['wall_s']:.1f} s"
    if not info.get("resumed"):
        return now + "."
    earlier = info.get("earlier") or {}
    before = f"{info['resumed']} were complete from an earlier run"
    if isinstance(earlier.get("wall_s"), int | float):
        before += f" ({earlier.get('ran')} cells in {earlier['wall_s']:.1f} s)"
    return f"{now}; {before}."


def _worst(rows: Sequence[Row], out: Path, shown: Sequence[str]) -> str:
    worst = worst_runs(rows)
    if not worst:
        return ""
    return f"<h2>Worst runs</h2>\n{_row_table(worst, out, shown)}"


def write_report(
    rows: Sequence[Row], out: Path, campaign: Campaign, info: Mapping[str, Any]
) -> Path:
    """Write ``out/report.html`` and its figures, ``out/figures/<metric>.svg`` (a figure of an
    earlier report that this one does not show is removed); return the page's path."""
    figures = out / FIGURES
    figures.mkdir(exist_ok=True)
    metrics = metric_names(rows)
    images, written = [], set()
    for metric in figure_metrics(rows):
        drawing = figure_svg(rows, metric)
        if drawing:
            path = figures / f"{metric}.svg"
            path.write_text(drawing, encoding="utf-8")
            written.add(path.name)
            images.append(f'<img src="{FIGURES}/{path.name}" alt="{html.escape(metric)}">')
    for stale in figures.iterdir():
        if stale.suffix in (".png", ".svg") and stale.name not in written:
            stale.unlink()
    outcomes = ", ".join(f"{n} {html.escape(k)}" for k, n in sorted(info["outcomes"].items()))
    shown = metrics[:4]
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>campaign {html.escape(campaign.name)}</title>
<style>{_CSS}</style></head><body>
<h1>Campaign {html.escape(campaign.name)}</h1>
<p>{html.escape(campaign.description)}</p>
<p>{len(rows)} cells: {outcomes}. Exit code {info["exit_code"]}. Bus {html.escape(campaign.bus)},
mode {html.escape(campaign.mode)}, seeds {list(campaign.seeds)}, Monte-Carlo draw seed
{campaign.draw_seed}. {_ran(info)} Table:
<a href="results.csv">results.csv</a>, <a href="results.parquet">results.parquet</a>,
<a href="junit.xml">junit.xml</a>.</p>
<h2>Pass rate</h2>
{_pass_matrix(rows, campaign)}
{_worst(rows, out, shown)}
<h2>Metric distributions</h2>
{"".join(images) or "<p>No run produced metrics.</p>"}
<h2>Every cell</h2>
{_row_table(rows, out, shown)}
</body></html>
"""
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
