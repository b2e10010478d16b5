"""``bench report``: an HTML page with PNG figures of one run, or of several overlaid.

The series come from the run's evidence (:mod:`bench.record.run_data`), the figures from
:mod:`bench.report.plots`, the page from :mod:`bench.report.page`; this module writes them into a
folder and is the ``bench report`` command.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench.record.folder import output_folder
from bench.record.run_data import Run, read_run
from bench.report.page import esc, figures_html, fmt, page, runs_html, scenario_rows, table
from bench.report.plots import COLOURS, SETTLE_BAND_MM, SITE_TOLERANCE_MM, write_figures
from protocol.errors import ConfigError

LOG = logging.getLogger(__name__)

__all__ = [
    "COLOURS",
    "SETTLE_BAND_MM",
    "SITE_TOLERANCE_MM",
    "Run",
    "add_cli",
    "esc",
    "figures_html",
    "fmt",
    "page",
    "read_run",
    "runs_html",
    "scenario_rows",
    "table",
    "write_figures",
    "write_report",
    "write_report_safely",
]


def write_report(run_dirs: Sequence[Path], out_dir: Path) -> Path:
    """The report of ``run_dirs`` (overlaid when several) in ``out_dir``; returns the HTML path.

    :raises ConfigError: no run given, or a folder that is not a run folder.
    """
    if not run_dirs:
        raise ConfigError("bench report: give at least one run folder")
    runs = [read_run(d) for d in run_dirs]
    out_dir = output_folder(out_dir, "-o")
    single = len(runs) == 1 and out_dir.resolve() == runs[0].folder.resolve()
    prefix = "report_" if single else ""
    figures = write_figures(runs, out_dir, prefix)
    title = "Run " + runs[0].label if len(runs) == 1 else f"{len(runs)} runs overlaid"
    path = out_dir / "report.html"
    path.write_text(page(title, runs_html(runs, figures)), encoding="utf-8")
    LOG.info("report written: %s (%d figures)", path, len(figures))
    return path


def write_report_safely(folder: Path) -> Path | None:
    """``bench run``'s report into its folder; a failure is one line on stderr, never the run's
    outcome (the run's evidence is already on disk). A run refused before it opened its bus (a
    configuration error: no CAN log) has nothing to report: no report, and no warning beside the
    error that already said why."""
    import sys

    if not (Path(folder) / "can.log").exists():
        return None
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
