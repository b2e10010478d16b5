"""``bench runs [DIR ...]``: the past runs under each DIR (default ``recordings/``), newest first,
one line each. Runs written with ``--out`` elsewhere are listed by naming their folder or a folder
above them: ``bench runs recordings ../my-runs``.

A run is a folder holding a ``summary.json``. Each line shows when the run started, its scenario,
controller and outcome, the settle time and the final error. Summaries are read defensively: a
missing key shows as ``-``, a summary that cannot be read still gets a line saying so, and both
the current keys (``outcome``, ``metrics``) and the older ones (``verdict``) are understood. A run
whose summary still says ``running`` while no process holds its folder's lock (the bench was
killed, or the machine went down) shows as ``died``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.record.folder import is_held
from bench.record.summary import RUNNING, read_summary
from protocol.errors import ConfigError

SUMMARY = "summary.json"
#: the outcome shown for a run whose summary says ``running`` but whose folder nobody holds
DIED = "died"
DEFAULT_DIR = Path("recordings")
COLUMNS = ("started (UTC)", "scenario", "controller", "outcome", "settle s", "final mm", "folder")


@dataclass(frozen=True)
class RunRow:
    """One past run as ``bench runs`` lists it."""

    started: datetime
    scenario: str
    controller: str
    outcome: str
    settle_time_s: float | None
    final_error_mm: float | None
    folder: Path

    def cells(self, root: Path | None) -> tuple[str, ...]:
        try:
            where = str(self.folder if root is None else self.folder.relative_to(root))
        except ValueError:
            where = str(self.folder)
        return (
            self.started.strftime("%Y-%m-%d %H:%M:%S"),
            self.scenario,
            self.controller,
            self.outcome,
            _number(self.settle_time_s, "{:.2f}"),
            _number(self.final_error_mm, "{:.4g}"),
            where,
        )


def _number(value: float | None, form: str) -> str:
    return "-" if value is None else form.format(value)


def _finite(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _text(value: object) -> str:
    return "-" if value is None or value == "" else str(value)


def _started(summary: Mapping[str, Any], path: Path) -> datetime:
    """``started_at`` of the summary; the file's modification time when it has none."""
    stamp = summary.get("started_at")
    if isinstance(stamp, str):
        try:
            parsed = datetime.fromisoformat(stamp.replace("Z", "+00:00"))
        except ValueError:
            pass
        else:
            return parsed.astimezone(UTC) if parsed.tzinfo else parsed.replace(tzinfo=UTC)
    return datetime.fromtimestamp(path.stat().st_mtime, UTC)


def read_run(path: Path) -> RunRow:
    """The row of the run whose ``summary.json`` is ``path``; never raises on a bad summary."""
    try:
        summary = read_summary(path)
    except ConfigError as err:
        reason = (
            "unreadable" if isinstance(err.__cause__, OSError | UnicodeDecodeError) else "not JSON"
        )
        return RunRow(_started({}, path), "-", "-", f"({reason} summary)", None, None, path.parent)
    metrics = summary.get("metrics")
    metrics = metrics if isinstance(metrics, dict) else {}
    outcome = _text(summary.get("outcome", summary.get("verdict")))
    if outcome == RUNNING and is_held(path.parent) is False:  # nobody holds its folder
        outcome = DIED
    return RunRow(
        started=_started(summary, path),
        scenario=_text(summary.get("scenario")),
        controller=_text(summary.get("controller")),
        outcome=outcome,
        settle_time_s=_finite(metrics.get("settle_time_s")),
        final_error_mm=_finite(metrics.get("final_error_mm")),
        folder=path.parent,
    )


def find_runs(root: Path) -> list[RunRow]:
    """Every run under ``root`` (at any depth), newest first."""
    rows = [read_run(path) for path in root.rglob(SUMMARY) if path.is_file()]
    return sorted(rows, key=lambda row: (row.started, str(row.folder)), reverse=True)


def format_table(rows: Iterable[RunRow], root: Path | None) -> str:
    """The rows as aligned columns under a header; folders relative to ``root`` (None: as
    found, for runs under several folders)."""
    lines = [COLUMNS, *(row.cells(root) for row in rows)]
    widths = [max(len(line[i]) for line in lines) for i in range(len(COLUMNS))]
    return "\n".join(
        "  ".join(cell.ljust(width) for cell, width in zip(line, widths, strict=True)).rstrip()
        for line in lines
    )


def add_parser(sub: Any, parents: Sequence[argparse.ArgumentParser] = ()) -> None:
    """Register ``bench runs`` on the ``bench`` sub-command parsers."""
    p = sub.add_parser(
        "runs",
        parents=list(parents),
        help="list past runs, newest first",
        description="List the runs under each DIR (every folder holding a summary.json), "
        "newest first: start time, scenario, controller, outcome, settle time, final error. "
        "Name the --out folders of runs written elsewhere.",
    )
    p.add_argument(
        "dirs", nargs="*", type=Path, default=[DEFAULT_DIR], metavar="DIR",
        help="where the run folders are, one or more (default: recordings)",
    )  # fmt: skip
    p.add_argument(
        "-n", "--limit", type=int, default=None, metavar="N", help="show only the newest N runs"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``bench runs``: print the table; a ConfigError (exit 2) for a bad DIR or N."""
    roots: list[Path] = list(args.dirs) or [DEFAULT_DIR]
    for root in roots:
        if not root.is_dir():
            raise ConfigError(
                f"runs: DIR {str(root)!r} is not a folder (give one holding run folders)"
            )
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"runs: --limit {args.limit} is out of range (at least 1)")
    found: dict[Path, RunRow] = {}
    for root in roots:
        for row in find_runs(root):
            found.setdefault(row.folder.resolve(), row)  # a run under two DIRs: once
    rows = sorted(found.values(), key=lambda r: (r.started, str(r.folder)), reverse=True)
    rows = rows[: args.limit]
    if not rows:
        print(f"no runs under {', '.join(str(r) for r in roots)}")
        return 0
    print(format_table(rows, roots[0] if len(roots) == 1 else None))
    return 0
