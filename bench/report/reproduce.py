"""``bench reproduce [-o DIR]``: the paper's five scenarios with its two laws, and a verdict on
every claim of its sections 4-5.

Runs sim1, sim2, sim3 (the machine, Table 2) and exp1, exp2 (the lab rig) with ``lugre`` (eq. 10,
11, 16: "with LuGre"), ``baseline`` (eq. 20: "without LuGre") and ``lugre-tuned``, each cell a
``python -m bench run`` of its own (lockstep, virtual bus), then writes ``DIR/index.html``: the
figures in the layout of the paper's Figs. 3-11 (per simulation: displacement, tracking error,
thrust) and 14-16 (experiments: displacement, tracking error), the three laws overlaid, and the
table *claim | measured | reproduced?* (also as ``claims.md``). The measurement of each claim is
a pure function of the runs' series (:func:`bench.report.paper_claims.measure_claims`); nothing
in the table is typed in. This module runs the cells and writes the page; the figures are
:mod:`bench.report.paper_figures`.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from bench.record.folder import output_folder
from bench.record.run_data import read_run
from bench.report.claim_measures import metric, mm
from bench.report.page import esc, figures_html, page, table
from bench.report.paper_claims import (
    CHANGE_S,
    EXPERIMENTS,
    LAWS,
    SCENARIOS,
    SIMULATIONS,
    WHY,
    Cells,
    Claim,
    claims_markdown,
    measure_claims,
)
from bench.report.paper_figures import LABELS, PAPER_FIGURES, paper_figures

__all__ = [
    "CHANGE_S",
    "EXPERIMENTS",
    "LABELS",
    "LAWS",
    "PAPER_FIGURES",
    "SCENARIOS",
    "SIMULATIONS",
    "WHY",
    "Cells",
    "Claim",
    "add_cli",
    "claims_markdown",
    "measure_claims",
    "paper_figures",
    "reproduce",
    "run_cells",
    "write_reproduction",
]


def run_cells(
    out_dir: Path,
    scenarios: Sequence[str] = SCENARIOS,
    laws: Sequence[str] = LAWS,
    quiet: bool = False,
) -> dict[tuple[str, str], Path]:
    """Run every (scenario, law) as its own ``bench run``; returns the run folders.

    A cell whose ``bench run`` exits 2 or 3 (not a verdict) is reported on stderr and left out.
    """
    folders = {}
    for scenario in scenarios:
        for law in laws:
            cell = out_dir / "runs" / f"{scenario}_{law}"
            if cell.exists():
                shutil.rmtree(cell)  # this command's own output of an earlier reproduction
            cmd = [
                sys.executable,
                "-m",
                "bench",
                "run",
                scenario,
                "--controller",
                law,
                "--out",
                str(cell),
                "--no-report",
                "--no-rrd",
                "--quiet",
            ]
            done = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if not quiet:
                print(f"reproduce: {scenario} {law}: exit {done.returncode}", flush=True)
            if done.returncode in (0, 1) and (cell / "summary.json").is_file():
                folders[(scenario, law)] = cell
            else:
                tail = (done.stderr or done.stdout).strip().splitlines()[-1:]
                print(
                    f"reproduce: {scenario} {law} gave no verdict (exit {done.returncode}): "
                    f"{' '.join(tail)}",
                    file=sys.stderr,
                )
    return folders


def write_reproduction(cells: Cells, out_dir: Path) -> Path:
    """index.html (figures, claims table, every run's verdict) and claims.md in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    claims = measure_claims(cells)
    (out_dir / "claims.md").write_text(claims_markdown(claims), encoding="utf-8")
    figures = paper_figures(cells, out_dir)
    rows = [
        (c.where, c.claim, c.measured, c.reproduced + (f": {c.why}" if c.why else ""))
        for c in claims
    ]
    verdicts = [
        (
            s,
            law,
            r.outcome,
            "; ".join(r.reasons) or "—",
            mm(metric(r, "settle_time_s"), 2),
            mm(metric(r, "final_error_mm"), 4),
            str(r.metrics.get("bound_switches", "—")),
            f'<a href="runs/{esc(r.folder.name)}/report.html">report</a>'
            if (r.folder / "report.html").is_file()
            else "",
        )
        for (s, law), r in sorted(cells.items())
    ]
    body = "\n".join(
        [
            (
                "<p>The paper's scenarios with its two laws (and lugre-tuned): lockstep, "
                "virtual bus, the rig emulator. Error e = encoder - r(t), the bench's "
                "reference.</p>"
            ),
            "<h2>Claims of sections 4-5</h2>",
            table(["section", "claim", "measured", "reproduced?"], rows),
            "<h2>Runs</h2>",
            table(
                [
                    "scenario",
                    "law",
                    "outcome",
                    "reasons",
                    "settle (s)",
                    "final (mm)",
                    "bound switches",
                    "",
                ],
                [(*(esc(x) for x in v[:-1]), v[-1]) for v in verdicts],
                raw=True,
            ),
            figures_html(figures),
        ]
    )
    path = out_dir / "index.html"
    path.write_text(page("Reproduction of the paper's sections 4-5", body), encoding="utf-8")
    return path


def reproduce(
    out_dir: Path,
    scenarios: Sequence[str] = SCENARIOS,
    laws: Sequence[str] = LAWS,
    quiet: bool = False,
) -> Path:
    """Run the cells and write the reproduction report; returns index.html.

    :raises ConfigError: ``out_dir`` cannot be made (before any cell runs).
    """
    out_dir = output_folder(out_dir)
    folders = run_cells(out_dir, scenarios, laws, quiet)
    cells = {key: read_run(folder) for key, folder in folders.items()}
    return write_reproduction(cells, out_dir)


def add_cli(sub: argparse._SubParsersAction) -> None:
    """``bench reproduce [-o DIR]``."""
    p = sub.add_parser(
        "reproduce",
        help="the paper's scenarios and claims, measured",
        description="Run sim1-3 and exp1-2 with lugre, baseline and lugre-tuned "
        "and write a reproduction report (figures as in the paper, a table of "
        "its claims: measured, reproduced?).",
    )
    p.add_argument(
        "-o",
        "--out",
        type=Path,
        default=Path("reproduction"),
        help="output folder (default: reproduction/)",
    )
    p.add_argument(
        "--scenarios",
        default=",".join(SCENARIOS),
        help=f"comma-separated subset of {','.join(SCENARIOS)}",
    )
    p.add_argument("--laws", default=",".join(LAWS), help="comma-separated controllers")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_do_reproduce)


def _do_reproduce(args: argparse.Namespace) -> int:
    from protocol.errors import ConfigError

    scenarios = [s for s in args.scenarios.split(",") if s]
    bad = [s for s in scenarios if s not in SCENARIOS]
    if bad or not scenarios:
        raise ConfigError(f"--scenarios {args.scenarios!r}: valid: {','.join(SCENARIOS)}")
    laws = [law for law in args.laws.split(",") if law]
    if not laws:
        raise ConfigError("--laws: give at least one controller")
    path = reproduce(args.out, scenarios, laws, args.quiet)
    print(f"reproduction: {path}")
    print((args.out / "claims.md").read_text(encoding="utf-8"))
    return 0
