"""The report's HTML: one self-contained page with the verdict, metrics and scenario tables of
the runs and their figures (PNG files beside it)."""

from __future__ import annotations

import html
from collections.abc import Sequence

from bench.record.run_data import Run
from bench.scenario.load import Scenario

STYLE = """body{font-family:sans-serif;max-width:1100px;margin:1em auto;color:#222}
table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;
font-size:13px;text-align:left}th{background:#f3f3f3}.pass{color:#080}.fail{color:#b00}
.error,.config-error{color:#a60}img{max-width:100%}
td.yes{background:#dff3df;color:#060;font-weight:bold}td.partly{background:#fff1cc;color:#850;
font-weight:bold}td.no{background:#f8dcdc;color:#a00;font-weight:bold}"""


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
