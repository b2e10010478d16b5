"""``bench reproduce [-o DIR]``: the paper's five scenarios with its two laws, and a verdict on
every claim of its sections 4-5.

Runs sim1, sim2, sim3 (the machine, Table 2) and exp1, exp2 (the lab rig) with ``lugre`` (eq. 10,
11, 16: "with LuGre"), ``baseline`` (eq. 20: "without LuGre") and ``lugre-tuned``, each cell a
``python -m bench run`` of its own (lockstep, virtual bus), then writes ``DIR/index.html``: the
figures in the layout of the paper's Figs. 3-11 (per simulation: displacement, tracking error,
thrust) and 14-16 (experiments: displacement, tracking error), the three laws overlaid, and the
table *claim | measured | reproduced?* (also as ``claims.md``). The measurement of each claim is
a pure function of the runs' series (:func:`bench.report.paper_claims.measure_claims`); nothing
in the table is typed in. What the paper does not give
(:data:`bench.report.paper_unknowns.UNKNOWNS`) is run once more with its alternative, and the
page lists the claims whose verdict changes with it. This module runs the cells and writes the
page; the figures are :mod:`bench.report.paper_figures`.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from bench.record.folder import output_folder
from bench.record.run_data import Run, read_run
from bench.report.claim_measures import metric, mm
from bench.report.page import esc, figures_html, page, table
from bench.report.paper_claims import (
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
from bench.report.paper_unknowns import UNKNOWNS, Unknown, variant

#: the laws whose claims the unknowns' alternatives are run for (the paper's two)
UNKNOWN_LAWS = ("lugre", "baseline")
#: what an exit code of ``bench run`` means in a reproduction (a verdict is not a failure of it)
_EXITS = {0: "pass", 1: "fail (a verdict: the claims table says why)"}

__all__ = [
    "EXPERIMENTS",
    "LABELS",
    "LAWS",
    "PAPER_FIGURES",
    "SCENARIOS",
    "SIMULATIONS",
    "UNKNOWNS",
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


def _run_cell(
    scenario: str, law: str, cell: Path, label: str, quiet: bool, evidence_only: bool
) -> Path | None:
    """One ``bench run`` into ``cell``; the folder if it gave a verdict (pass or fail)."""
    if cell.exists():
        shutil.rmtree(cell)  # this command's own output of an earlier reproduction
    cmd = [sys.executable, "-m", "bench", "run", scenario, "--controller", law]
    cmd += ["--out", str(cell), "--quiet"]
    if evidence_only:
        cmd += ["--no-report", "--no-rrd"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode in _EXITS and (cell / "summary.json").is_file():
        if not quiet:
            print(f"reproduce: {label}: {_EXITS[done.returncode]}", flush=True)
        return cell
    tail = (done.stderr or done.stdout).strip().splitlines()[-1:]
    print(
        f"reproduce: {label} gave no verdict (exit {done.returncode}): {' '.join(tail)}",
        file=sys.stderr,
    )
    return None


def run_cells(
    out_dir: Path,
    scenarios: Sequence[str] = SCENARIOS,
    laws: Sequence[str] = LAWS,
    quiet: bool = False,
    evidence_only: bool = False,
) -> dict[tuple[str, str], Path]:
    """Run every (scenario, law) as its own ``bench run``; returns the run folders.

    Each run writes its report and ``run.rrd`` unless ``evidence_only``. A cell whose
    ``bench run`` exits 2 or 3 (not a verdict) is reported on stderr and left out.
    """
    folders = {}
    for scenario in scenarios:
        for law in laws:
            cell = out_dir / "runs" / f"{scenario}_{law}"
            done = _run_cell(scenario, law, cell, f"{scenario} {law}", quiet, evidence_only)
            if done is not None:
                folders[(scenario, law)] = done
    return folders


def run_unknowns(
    out_dir: Path, scenarios: Sequence[str], laws: Sequence[str], quiet: bool = False
) -> dict[str, dict[tuple[str, str], Path]]:
    """Each unknown's alternative of the scenarios it acts on, with the paper's two laws."""
    out: dict[str, dict[tuple[str, str], Path]] = {}
    for unknown in UNKNOWNS:
        folders = {}
        for scenario in (s for s in unknown.scenarios if s in scenarios):
            path = variant(unknown, scenario, out_dir / "variants")
            for law in (law for law in UNKNOWN_LAWS if law in laws):
                cell = out_dir / "runs" / unknown.key / f"{scenario}_{law}"
                label = f"{scenario} {law}, {unknown.what}: {unknown.alternative}"
                done = _run_cell(str(path), law, cell, label, quiet, evidence_only=True)
                if done is not None:
                    folders[(scenario, law)] = done
        out[unknown.key] = folders
    return out


def sensitivity(
    cells: Cells, alternatives: dict[str, Cells]
) -> list[tuple[Unknown, list[tuple[str, str, str]]]]:
    """For each unknown, the claims whose verdict its alternative changes:
    ``(claim, verdict as chosen, verdict with the alternative)``."""
    chosen = {c.claim: c.reproduced for c in measure_claims(cells)}
    rows = []
    for unknown in UNKNOWNS:
        alt = alternatives.get(unknown.key)
        if not alt:
            continue
        changed = [
            (c.claim, chosen.get(c.claim, "—"), c.reproduced)
            for c in measure_claims({**cells, **alt})
            if chosen.get(c.claim) != c.reproduced
        ]
        rows.append((unknown, changed))
    return rows


def unknowns_markdown(rows: Sequence[tuple[Unknown, list[tuple[str, str, str]]]]) -> str:
    lines = [
        "| the paper does not give | chosen | alternative run | claims whose verdict changes |",
        "|---|---|---|---|",
    ]
    for unknown, changed in rows:
        what = "; ".join(f"{c}: {a} -> {b}" for c, a, b in changed) or "none"
        lines.append(f"| {unknown.what} | {unknown.chosen} | {unknown.alternative} | {what} |")
    return "\n".join(lines) + "\n"


def _verdict_cell(c: Claim) -> str:
    word = c.reproduced.split(":")[0]
    why = f": {esc(c.why)}" if c.why else ""
    return f'<td class="{esc(word)}">{esc(word)}</td><td>{why.removeprefix(": ")}</td>'


def _links(r: Run, out_dir: Path) -> str:
    links = []
    for name, label in (("report.html", "report"), ("run.rrd", "run.rrd")):
        if (r.folder / name).is_file():
            href = (
                (r.folder / name).relative_to(out_dir)
                if r.folder.is_relative_to(out_dir)
                else (r.folder / name)
            )
            links.append(f'<a href="{esc(href.as_posix())}">{label}</a>')
    return " ".join(links) or "evidence only (can.log, summary.json)"


def write_reproduction(
    cells: Cells, out_dir: Path, alternatives: dict[str, Cells] | None = None
) -> Path:
    """index.html (claims, the unknowns' sensitivity, every run's verdict, the figures) and
    claims.md in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    claims = measure_claims(cells)
    sens = sensitivity(cells, alternatives or {})
    markdown = claims_markdown(claims)
    if sens:
        markdown += "\n" + unknowns_markdown(sens)
    (out_dir / "claims.md").write_text(markdown, encoding="utf-8")
    figures = paper_figures(cells, out_dir)
    claim_rows = "".join(
        f"<tr><td>{esc(c.where)}</td><td>{esc(c.claim)}</td><td>{esc(c.measured)}</td>"
        f"{_verdict_cell(c)}</tr>"
        for c in claims
    )
    counts = {w: sum(c.reproduced == w for c in claims) for w in ("yes", "partly", "no")}
    unknown_rows = [
        (
            u.what,
            u.chosen,
            u.alternative,
            "; ".join(f"{c}: {a} → {b}" for c, a, b in changed) or "none",
        )
        for u, changed in sens
    ]
    verdicts = [
        (
            s,
            law,
            f'<span class="{esc(r.outcome)}">{esc(r.outcome)}</span>',
            esc("; ".join(r.reasons) or "—"),
            esc(mm(metric(r, "settle_time_s"), 2)),
            esc(mm(metric(r, "final_error_mm"), 3)),
            esc(r.metrics.get("bound_switches", "—")),
            _links(r, out_dir),
        )
        for (s, law), r in sorted(cells.items())
    ]
    body = "\n".join(
        [
            (
                "<p>The paper's scenarios with its two laws (and lugre-tuned): lockstep, "
                "virtual bus, the rig emulator. Error e = encoder - r(t), the bench's "
                f"reference. Claims reproduced: <b>{counts['yes']} yes</b>, "
                f"{counts['partly']} partly, {counts['no']} no.</p>"
            ),
            "<h2>Claims of sections 4-5</h2>",
            "<table><tr><th>section</th><th>claim</th><th>measured</th><th>reproduced?</th>"
            f"<th>why not</th></tr>{claim_rows}</table>",
            "<h2>What the paper does not give</h2>" if unknown_rows else "",
            table(
                ["the paper does not give", "chosen", "alternative run", "claims that change"],
                unknown_rows,
            )
            if unknown_rows
            else "",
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
                    "recording",
                ],
                verdicts,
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
    unknowns: bool = True,
) -> Path:
    """Run the cells (and, with ``unknowns``, each unknown's alternative) and write the
    reproduction report; returns index.html.

    :raises ConfigError: ``out_dir`` cannot be made (before any cell runs).
    """
    out_dir = output_folder(out_dir)
    folders = run_cells(out_dir, scenarios, laws, quiet)
    cells = {key: read_run(folder) for key, folder in folders.items()}
    alternatives: dict[str, Cells] = {}
    if unknowns:
        for key, alt in run_unknowns(out_dir, scenarios, laws, quiet).items():
            alternatives[key] = {cell: read_run(folder) for cell, folder in alt.items()}
    return write_reproduction(cells, out_dir, alternatives)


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
    p.add_argument(
        "--no-unknowns",
        action="store_true",
        help="do not run the alternatives of what the paper does not give",
    )
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_do_reproduce)


def _do_reproduce(args: argparse.Namespace) -> int:
    from protocol.errors import ConfigError

    scenarios = [s for s in args.scenarios.split(",") if s]
    bad = [s for s in scenarios if s not in SCENARIOS]
    if bad or not scenarios:
        raise ConfigError(f"--scenarios {args.scenarios!r}: valid: {','.join(SCENARIOS)}")
    from controller.cli import LAW_NAMES

    laws = [law for law in args.laws.split(",") if law]
    unknown = [law for law in laws if law not in LAW_NAMES and ":" not in law]
    if unknown or not laws:
        raise ConfigError(
            f"--laws {args.laws!r}: give controllers of {', '.join(LAW_NAMES)} or module:Class"
        )
    path = reproduce(args.out, scenarios, laws, args.quiet, not args.no_unknowns)
    print(f"reproduction: {path}")
    print((args.out / "claims.md").read_text(encoding="utf-8"))
    return 0
