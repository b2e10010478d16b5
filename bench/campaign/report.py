"""The campaign report: ``report.html`` that answers "did it pass, and why" in its first screen
(the verdict banner of every page: how many cells passed, and each cell that failed or could not
run with its reasons, linked to its run), then the pass-rate matrix, metric distributions per
controller and perturbation (SVG box plots, :mod:`bench.campaign.boxplot`), the worst runs and
every cell.

Each run is linked to its own ``report.html`` when the run left one, else to its
``summary.json``; this page does not redo the report of a single run. A metric is named to the
reader by :mod:`bench.scenario.metric_info` (``final error / mm``), the table the judge reads.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bench.campaign.boxplot import Panel, svg
from bench.campaign.file import Campaign
from bench.campaign.results import FIXED_COLUMNS, NOT_RUN, REASON_SEPARATOR, Row
from bench.report.page import banner, page, worst_outcome
from bench.scenario.metric_info import info as describe

WORST = 10
#: cells that did not pass named one by one in the banner; beyond, how many more
BANNER_CELLS = 8
FIGURE_METRICS = ("final_error_mm", "max_error_mm", "settle_time_s", "peak_thrust_kN")
FIGURES = "figures"
_SEVERITY = {"error": 3, "config-error": 3, "fail": 2, "pass": 0}
# the metric that ranks runs of equal outcome, first one present
_RANK_BY = ("max_error_mm", "final_error_mm", "rms_error_mm")
#: the banner's word for the campaign's worst outcome
_WORDS = {"pass": "PASS", "fail": "FAIL", "error": "ERROR", "config-error": "ERROR"}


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
                f'<td class="num" style="background:{shade}">{passed}/{len(sel)} '
                f"{100 * share:.0f}%{extra}</td>"
            )
        body.append(
            f"<tr><td>{html.escape(scenario)}</td><td>{html.escape(perturb)}</td>"
            f"{''.join(cells)}</tr>"
        )
    return f"<table><tr><th>scenario</th><th>perturbation</th>{head}</tr>{''.join(body)}</table>"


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
    about = describe(metric)
    perturbs = list(dict.fromkeys(str(r["perturb"]) for r in rows))
    controllers = list(dict.fromkeys(str(r["controller"]) for r in rows))
    panels = []
    for scenario in scenarios:
        points = {
            p: {
                c: _points(rows, metric, scenario=scenario, perturb=p, controller=c)
                for c in controllers
            }
            for p in perturbs
        }
        panels.append(
            Panel(
                scenario,
                {
                    p: {c: [v for v, _ in pts] for c, pts in by_c.items()}
                    for p, by_c in points.items()
                },
                {
                    p: {c: [ok for _, ok in pts] for c, pts in by_c.items()}
                    for p, by_c in points.items()
                },
            )
        )
    return svg(about.label, about.axis, panels, controllers)


def _points(rows: Sequence[Row], metric: str, **where: str) -> list[tuple[float, bool]]:
    """``(value, passed)`` of each run of ``where`` with a finite ``metric``."""
    return [
        (float(r[metric]), r.get("outcome", "pass") == "pass")
        for r in rows
        if all(r[key] == value for key, value in where.items())
        and isinstance(r.get(metric), int | float)
        and math.isfinite(r[metric])
    ]


def _metric_head(metric: str) -> str:
    return f'<th title="{html.escape(metric)}">{html.escape(describe(metric).axis)}</th>'


def _row_table(rows: Sequence[Row], out: Path, metrics: Sequence[str], id_: str = "") -> str:
    head = "".join(_metric_head(m) for m in metrics)
    lines = []
    for row in rows:
        outcome = html.escape(str(row["outcome"]))
        values = "".join(f'<td class="num">{_fmt(row.get(m))}</td>' for m in metrics)
        lines.append(
            f'<tr><td><a href="{html.escape(_run_link(out, row))}">'
            f'{html.escape(str(row["cell"]))}</a></td><td class="{outcome}">{outcome}</td>'
            f"{values}<td>{html.escape(_reasons(row))}</td></tr>"
        )
    anchor = f' id="{id_}"' if id_ else ""
    return (
        f"<table{anchor}><tr><th>cell</th><th>outcome</th>{head}"
        f"<th>reasons</th></tr>{''.join(lines)}</table>"
    )


def _reasons(row: Row) -> str:
    return "; ".join(str(row.get("reasons") or "").split(REASON_SEPARATOR))


def _fmt(value: Any) -> str:
    if isinstance(value, int | float) and math.isfinite(value):
        return f"{value:.4g}"
    return ""


def _ran(run: Mapping[str, Any]) -> str:
    """How the cells ran: now, and (resumed) earlier."""
    where = html.escape(str(run["scheduler"]))
    earlier = run.get("earlier") or {}
    before = f"{run['resumed']} were complete from an earlier run"
    if isinstance(earlier.get("wall_s"), int | float):
        before += f" ({earlier.get('ran')} cells in {earlier['wall_s']:.1f} s)"
    if not run["ran"]:
        return f"No cell ran now: {before}."
    now = f"{run['ran']} cells ran on {where} in {run['wall_s']:.1f} s"
    return f"{now}; {before}." if run.get("resumed") else now + "."


def _cell_line(row: Row, out: Path) -> str:
    outcome = html.escape(str(row["outcome"]))
    reasons = _reasons(row)
    return (
        f'<b class="{outcome}">{outcome}</b> <a href="{html.escape(_run_link(out, row))}">'
        f"{html.escape(str(row['cell']))}</a>" + (f": {html.escape(reasons)}" if reasons else "")
    )


def verdict(rows: Sequence[Row], out: Path, campaign: Campaign) -> str:
    """The banner: the worst outcome in large, how many cells passed, failed and could not run,
    and each cell that did not pass (could not run first, then the worst failed) with its
    reasons, linked to its run (the first :data:`BANNER_CELLS`, then how many more)."""
    passed = sum(r["outcome"] == "pass" for r in rows)
    failed = sum(r["outcome"] == "fail" for r in rows)
    not_run = sum(r["outcome"] in NOT_RUN for r in rows)
    worst = worst_outcome(str(r["outcome"]) for r in rows)
    counts = [f"{passed} of {len(rows)} cells passed"]
    counts += [f"{failed} failed"] if failed else []
    counts += [f"{not_run} could not run"] if not_run else []
    what = (
        f"{', '.join(counts)} — campaign {html.escape(campaign.name)}, "
        f"{html.escape(campaign.mode)} on {html.escape(campaign.bus)}"
    )
    bad = sorted((r for r in rows if r["outcome"] != "pass"), key=_rank, reverse=True)
    items = [_cell_line(r, out) for r in bad[:BANNER_CELLS]]
    if len(bad) > BANNER_CELLS:
        items.append(
            f'… and {len(bad) - BANNER_CELLS} more that did not pass: <a href="#cells">every '
            "cell</a>"
        )
    if not bad:
        items = ["every cell is within its limits"]
    return banner(worst, _WORDS.get(worst, worst.upper()), items, what)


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
            images.append(
                f'<img src="{FIGURES}/{path.name}" alt="{html.escape(describe(metric).axis)}">'
            )
    for stale in figures.iterdir():
        if stale.suffix in (".png", ".svg") and stale.name not in written:
            stale.unlink()
    outcomes = ", ".join(f"{n} {html.escape(k)}" for k, n in sorted(info["outcomes"].items()))
    shown = metrics[:4]
    body = f"""{verdict(rows, out, campaign)}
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
{"".join(images) or "<p>No figure: none of the main metrics varies between the cells.</p>"}
<h2>Every cell</h2>
{_row_table(rows, out, shown, "cells")}"""
    path = out / "report.html"
    path.write_text(page(f"Campaign {campaign.name}", body), encoding="utf-8")
    return path
