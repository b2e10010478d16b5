"""The report's HTML: one self-contained page (PNG figures beside it) that answers "did it pass,
and why" in its first screen: a verdict banner with the reasons, then every metric beside its
limit, its margin and pass/fail (the judged ones first), then the figures, the scenario and the
run's particulars."""

from __future__ import annotations

import html
from collections.abc import Iterable, Sequence

from bench.record.run_data import Run
from bench.report.measures import Measurement, measurements, with_unit
from bench.scenario.load import Scenario

STYLE = """body{font-family:sans-serif;max-width:1200px;margin:0.6em auto;color:#222;
padding:0 0.6em}h1{font-size:1.35em;margin:0.2em 0}h2{font-size:1.1em;margin:0.9em 0 0.3em}
table{border-collapse:collapse;margin:0.4em 0}td,th{border:1px solid #ccc;padding:2px 6px;
font-size:13px;text-align:left}th{background:#f3f3f3}td.num{text-align:right;
font-variant-numeric:tabular-nums}.pass{color:#080}.fail{color:#b00}
.error,.config-error{color:#a60}img{max-width:100%}
td.yes{background:#dff3df;color:#060;font-weight:bold}td.partly{background:#fff1cc;color:#850;
font-weight:bold}td.no{background:#f8dcdc;color:#a00;font-weight:bold}
.verdict{border-radius:6px;padding:0.5em 0.9em;margin:0.4em 0 0.6em;border:2px solid}
.verdict.pass{background:#e3f5e3;border-color:#3a3;color:#143d14}
.verdict.fail{background:#fbe3e3;border-color:#c33;color:#5a1010}
.verdict.error,.verdict.config-error,.verdict.unknown{background:#fff1d6;border-color:#c80;
color:#5a3a00}.verdict .word{font-size:1.6em;font-weight:bold;margin-right:0.6em}
.verdict ul{margin:0.3em 0 0 1.2em;padding:0}.verdict li{margin:0.1em 0}
.verdict .what{font-size:0.95em}tr.unjudged td{color:#666}
td.ok{background:#e3f5e3;color:#060;font-weight:bold}
td.bad{background:#fbe3e3;color:#a00;font-weight:bold}"""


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


OUTCOME_WORDS = {
    "pass": "PASS",
    "fail": "FAIL",
    "error": "ERROR: the run is invalid",
    "config-error": "CONFIGURATION ERROR",
}


def _css(outcome: str) -> str:
    return outcome if outcome in OUTCOME_WORDS else "unknown"


def _what(r: Run) -> str:
    s = r.summary
    return (
        f"{esc(r.scenario.name)} with {esc(s.get('controller', '?'))}, "
        f"{esc(s.get('mode', '?'))} on {esc(s.get('bus', '?'))}, seed {esc(s.get('seed', '?'))}"
    )


def worst_outcome(outcomes: Iterable[str]) -> str:
    """The worst of several outcomes: an invalid run above a failed one above a pass."""
    rank = {"pass": 0, "fail": 1, "error": 2, "config-error": 3}
    return max(outcomes, key=lambda o: rank.get(o, 4), default="pass")


def banner(outcome: str, word: str, items: Sequence[str], what: str = "") -> str:
    """The verdict banner every page opens with (``id="verdict"``): ``word`` in large (PASS,
    FAIL, "1 of 2 passed"), coloured by ``outcome``, ``what`` beside it and ``items`` below, a
    line each: the reasons. ``what`` and ``items`` are HTML (escaped by the caller)."""
    beside = f'<span class="what">{what}</span>' if what else ""
    lines = "".join(f"<li>{item}</li>" for item in items)
    return (
        f'<div class="verdict {_css(outcome)}" id="verdict"><span class="word">{esc(word)}'
        f"</span>{beside}<ul>{lines}</ul></div>"
    )


def verdict_banner(r: Run, measured: Sequence[Measurement]) -> str:
    """The outcome in large, what ran, and why: the reasons, or for a pass the judged metrics
    that passed with their margins."""
    word = OUTCOME_WORDS.get(r.outcome, r.outcome.upper())
    if r.reasons:
        why = [esc(text) for text in r.reasons]
    else:
        why = [
            f"{esc(m.info.label)} {esc(with_unit(m.value, m.info.unit))} within "
            f"{esc(with_unit(m.limit, m.info.unit))}"
            for m in measured
            if m.passed
        ] or ["no limit was exceeded"]
    return banner(r.outcome, word, why, _what(r))


def _result(m: Measurement) -> tuple[str, str]:
    """``(css class, text)`` of a measurement's result cell."""
    if m.passed is None:
        return "", "not judged"
    return ("ok", "pass") if m.passed else ("bad", "FAIL")


def measurements_table(measured: Sequence[Measurement]) -> str:
    """Each metric beside its limit, its margin (limit - value) and pass/fail."""
    rows = []
    for m in measured:
        css, text = _result(m)
        value = esc(with_unit(m.value, m.info.unit))
        limit = "" if m.limit is None else "≤ " + esc(with_unit(m.limit, m.info.unit))
        margin = "" if m.margin is None else esc(with_unit(m.margin, m.info.unit))
        rows.append(
            f'<tr class="{"unjudged" if m.passed is None else ""}">'
            f'<td title="{esc(m.info.name)}">{esc(m.info.label)}</td><td class="num">{value}</td>'
            f'<td class="num">{limit}</td><td class="num">{margin}</td>'
            f'<td class="{css}">{text}</td></tr>'
        )
    head = "".join(f"<th>{h}</th>" for h in ("metric", "value", "limit", "margin", "result"))
    return f'<table class="measurements"><tr>{head}</tr>{"".join(rows)}</table>'


def _measured(r: Run) -> list[Measurement]:
    return measurements(
        r.metrics, r.scenario.expect, r.summary.get("mode") == "realtime", r.scenario.period_s
    )


def overlay_table(runs: Sequence[Run]) -> str:
    """Several runs: a row per metric, a cell per run with its value, limit and result."""
    per_run = [{m.info.name: m for m in _measured(r)} for r in runs]
    names: list[str] = []
    for r, measured in zip(runs, per_run, strict=True):
        del r
        names += [n for n in measured if n not in names]
    judged = [n for n in names if any(m.get(n) and m[n].passed is not None for m in per_run)]
    names = judged + [n for n in names if n not in judged]
    rows = []
    for n in names:
        cells = []
        label = ""
        for measured in per_run:
            m = measured.get(n)
            if m is None:
                cells.append("<td></td>")
                continue
            label = m.info.label
            css, text = _result(m)
            limit = f" ≤ {with_unit(m.limit, m.info.unit)}" if m.limit is not None else ""
            verdict = f" {text}" if m.passed is not None else ""
            cells.append(
                f'<td class="num {css}">{esc(with_unit(m.value, m.info.unit))}'
                f"{esc(limit)}{esc(verdict)}</td>"
            )
        rows.append(f'<tr><td title="{esc(n)}">{esc(label)}</td>{"".join(cells)}</tr>')
    head = "".join(f"<th>{esc(r.label)}<br>{esc(r.folder.name)}</th>" for r in runs)
    return f'<table class="measurements"><tr><th>metric</th>{head}</tr>{"".join(rows)}</table>'


def overlay_banner(runs: Sequence[Run]) -> str:
    """Several runs: how many passed in large, a line per run with its outcome and reasons."""
    passed = sum(r.outcome == "pass" for r in runs)
    items = [
        f'<b class="{_css(r.outcome)}">{esc(r.outcome)}</b> {esc(r.label)} '
        f"({esc(r.folder.name)})" + (f": {esc('; '.join(r.reasons))}" if r.reasons else "")
        for r in runs
    ]
    return banner(worst_outcome(r.outcome for r in runs), f"{passed} of {len(runs)} passed", items)


def runs_html(runs: Sequence[Run], figures: Sequence[tuple[str, str]] = ()) -> str:
    """The verdict banner, the measurements against their limits, the figures, the scenarios
    and the runs' particulars."""
    if len(runs) == 1:
        measured = _measured(runs[0])
        parts = [verdict_banner(runs[0], measured), measurements_table(measured)]
    else:
        parts = [overlay_banner(runs), overlay_table(runs)]
    parts.append(figures_html(figures))
    seen: set[str] = set()
    for r in runs:
        key = r.scenario.to_toml()
        if key in seen:
            continue
        seen.add(key)
        parts.append(f"<h2>Scenario {esc(r.scenario.name)}</h2>")
        parts.append(table(["key", "value"], scenario_rows(r.scenario)))
    particulars = [
        (
            esc(r.label),
            f'<span class="{_css(r.outcome)}">{esc(r.outcome)}</span>',
            esc(r.summary.get("bus", "?")),
            esc(r.summary.get("mode", "?")),
            esc(r.summary.get("seed", "?")),
            esc(r.summary.get("started_at", "?")),
            esc(r.folder.name),
        )
        for r in runs
    ]
    parts.append("<h2>Runs</h2>")
    header = ["run", "outcome", "bus", "mode", "seed", "started (UTC)", "folder"]
    parts.append(table(header, particulars, raw=True))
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
