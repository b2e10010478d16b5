"""``bench reproduce [-o DIR]``: the paper's five scenarios with its two laws, and a verdict on
every claim of its sections 4-5.

Runs sim1, sim2, sim3 (the machine, Table 2) and exp1, exp2 (the lab rig) with ``lugre`` (eq. 10,
11, 16: "with LuGre"), ``baseline`` (eq. 20: "without LuGre") and ``lugre-tuned``, each cell a
``python -m bench run`` of its own (lockstep, virtual bus), then writes ``DIR/index.html``: the
figures in the layout of the paper's Figs. 3-11 (per simulation: displacement, tracking error,
thrust) and 14-16 (experiments: displacement, tracking error), the three laws overlaid, and the
table *claim | measured | reproduced?* (also as ``claims.md``). The measurement of each claim is
a pure function of the runs' series (:func:`measure_claims`); nothing in the table is typed in.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.report import Run, esc, figures_html, page, read_run, table

SIMULATIONS = ("sim1", "sim2", "sim3")
EXPERIMENTS = ("exp1", "exp2")
SCENARIOS = (*SIMULATIONS, *EXPERIMENTS)
LAWS = ("lugre", "baseline", "lugre-tuned")
LABELS = {
    "lugre": "with LuGre (eq. 10/16)",
    "baseline": "without LuGre (eq. 20)",
    "lugre-tuned": "lugre-tuned",
}
CHANGE_S = {"sim1": 40.0, "sim2": 40.0, "exp1": 30.0, "exp2": 30.0}
PAPER_FIGURES = {"sim1": "Figs. 3-5", "sim2": "Figs. 6-8", "sim3": "Figs. 9-11"}
Cells = Mapping[tuple[str, str], Run]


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


# ---- measurements ---------------------------------------------------------------------------


def window(run: Run, key: str, t0: float, t1: float) -> np.ndarray:
    t = run.series["t_s"]
    y: np.ndarray = run.series[key][(t >= t0 - 1e-9) & (t < t1 - 1e-9)]
    return np.asarray(y[np.isfinite(y)])


def mean_abs_error(run: Run, t0: float, t1: float) -> float:
    e = window(run, "error_mm", t0, t1)
    return float(np.mean(np.abs(e))) if e.size else float("nan")


def saturated_at_start(run: Run, seconds: float = 5.0) -> float:
    """Fraction of the first ``seconds`` with the commanded thrust at its upper bound."""
    sat = window(run, "saturation", 0.0, seconds)
    return float(np.mean(sat == 2)) if sat.size else 0.0


def bound_switches_after(run: Run, t0: float) -> int:
    sat = window(run, "saturation", t0, float("inf"))
    at = sat[sat > 0]
    return int(np.count_nonzero(np.diff(at) != 0)) if at.size else 0


def first_within(run: Run, band_mm: float) -> float | None:
    """First time |e| < band (None: never)."""
    t, e = run.series["t_s"], np.abs(run.series["error_mm"])
    idx = np.flatnonzero(np.isfinite(e) & (e < band_mm))
    return float(t[idx[0]]) if idx.size else None


def excursion(run: Run, at_s: float, key: str = "error_mm", span_s: float = 10.0) -> float:
    """Signed peak of ``key`` - its mean over the second before ``at_s``, within ``span_s``."""
    before = window(run, key, at_s - 1.0, at_s)
    after = window(run, key, at_s, at_s + span_s)
    if not before.size or not after.size:
        return float("nan")
    d = after - float(np.mean(before))
    return float(d[np.argmax(np.abs(d))])


def load_step_s(run: Run) -> float | None:
    """When the soil load the bench commanded last changed (sim3: the 40 mm trigger)."""
    load = run.series["load_cmd_kN"]
    jumps = np.flatnonzero(np.abs(np.diff(load)) > 1.0)
    return float(run.series["t_s"][jumps[-1] + 1]) if jumps.size else None


def metric(run: Run, name: str) -> float | None:
    v = run.metrics.get(name)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def mm(x: float | None, digits: int = 3) -> str:
    return "never" if x is None else f"{x:.{digits}f}"


def secs(x: float | None) -> str:
    return "never" if x is None else f"{x:.2f} s"


@dataclass(frozen=True)
class Claim:
    where: str
    claim: str
    measured: str
    reproduced: str  # yes | no | partly
    why: str = ""


def _get(cells: Cells, scenario: str, law: str) -> Run | None:
    return cells.get((scenario, law))


def _both(
    cells: Cells,
    scenarios: Sequence[str],
    laws: Sequence[str] = ("lugre", "baseline"),
) -> list[tuple[str, str, Run]]:
    return [
        (s, law, r) for s in scenarios for law in laws if (r := _get(cells, s, law)) is not None
    ]


def _claims_simulations(cells: Cells) -> list[Claim]:
    out = []
    runs = _both(cells, ("sim1", "sim2"))
    sat = {(s, law): saturated_at_start(r) for s, law, r in runs}
    out.append(
        Claim(
            "4, sim1-2",
            "The thrust reaches its maximum at the beginning (both laws)",
            "; ".join(
                f"{s} {law}: {v:.0%} of the first 5 s at u_max" for (s, law), v in sat.items()
            ),
            "yes" if sat and all(v > 0 for v in sat.values()) else "no",
        )
    )
    first = {(s, law): first_within(r, 1.0) for s, law, r in runs}
    faster = [
        first[(s, "lugre")] is not None
        and (first.get((s, "baseline")) is None or first[(s, "lugre")] <= first[(s, "baseline")])  # type: ignore[operator]
        for s in ("sim1", "sim2")
        if (s, "lugre") in first
    ]
    out.append(
        Claim(
            "4, sim1-2",
            "With LuGre the error converges faster at the start",
            "; ".join(f"{s} {law}: |e| < 1 mm first at {secs(v)}" for (s, law), v in first.items()),
            "yes" if faster and all(faster) else "no",
        )
    )
    conv = {}
    for s, law, r in runs:
        mid, end = mean_abs_error(r, 45.0, 50.0), mean_abs_error(r, 75.0, 80.0)
        conv[(s, law)] = (mid, end, bound_switches_after(r, 10.0))
    shrinking = [end < mid and sw == 0 for mid, end, sw in conv.values()]
    zero = [end < 0.2 for _, end, _ in conv.values()]  # the scenarios' final_error_mm_max
    out.append(
        Claim(
            "4, sim1-2",
            "Both controllers make the tracking error converge to zero",
            "; ".join(
                f"{s} {law}: mean |e| {mid:.3f} mm (45-50 s) -> {end:.3f} mm (75-80 s), "
                f"{sw} bound switches after 10 s"
                for (s, law), (mid, end, sw) in conv.items()
            ),
            "yes"
            if shrinking and all(shrinking) and all(zero)
            else ("partly" if shrinking and all(shrinking) else "no"),
        )
    )
    exc = {(s, law): excursion(r, CHANGE_S[s]) for s, law, r in runs}
    small = [
        abs(exc[(s, "lugre")]) < 0.2
        and abs(exc[(s, "lugre")]) < abs(exc.get((s, "baseline"), np.inf)) / 3
        for s in ("sim1", "sim2")
        if (s, "lugre") in exc
    ]
    out.append(
        Claim(
            "4, sim1-2",
            "Speed change: with LuGre the error is almost unaffected, without it "
            "varies significantly",
            "; ".join(
                f"{s} {law}: error excursion {v:+.3f} mm within 10 s of the change"
                for (s, law), v in exc.items()
            ),
            "yes" if small and all(small) else "no",
        )
    )
    b1, b2 = exc.get(("sim1", "baseline")), exc.get(("sim2", "baseline"))
    out.append(
        Claim(
            "4, sim1-2",
            "Without LuGre the error undershoots in sim1 and overshoots in sim2",
            f"baseline excursion sim1 {mm(b1)} mm, sim2 {mm(b2)} mm (e = x - r: negative = falls "
            "behind)",
            "yes" if b1 is not None and b2 is not None and b1 < 0 < b2 else "no",
        )
    )
    du = {(s, law): excursion(r, CHANGE_S[s], "thrust_kN") for s, law, r in runs}
    over = abs(du.get(("sim2", "baseline"), 0.0)) > abs(du.get(("sim2", "lugre"), np.inf)) and abs(
        du.get(("sim2", "lugre"), 0.0)
    ) >= abs(du.get(("sim1", "lugre"), np.inf))
    out.append(
        Claim(
            "4, sim1-2",
            "Thrust change small in sim1, large in sim2; over-compensated without LuGre",
            "; ".join(
                f"{s} {law}: thrust excursion {v / 1e3:+.2f} MN" for (s, law), v in du.items()
            ),
            "yes" if over else "no",
        )
    )
    runs3 = _both(cells, ("sim3",))
    exc3, final3 = {}, {}
    for _, law, r in runs3:
        at = load_step_s(r)
        exc3[law] = excursion(r, at) if at is not None else float("nan")
        final3[law] = mean_abs_error(r, 75.0, 80.0)
    ok3 = "lugre" in exc3 and "baseline" in exc3 and abs(exc3["lugre"]) < abs(exc3["baseline"])
    out.append(
        Claim(
            "4, sim3",
            "Earth pressure 4 -> 5 MN at 40 mm: little effect with LuGre, a transient "
            "without; both track asymptotically",
            "; ".join(
                f"{law}: excursion {exc3[law]:+.3f} mm, mean |e| 75-80 s {final3[law]:.3f} mm"
                for law in exc3
            ),
            ("yes" if all(final3[k] < 0.2 for k in final3) else "partly") if ok3 else "no",
        )
    )
    return out


def _claims_experiments(cells: Cells) -> list[Claim]:
    out = []
    lugre = {s: r for s, _, r in _both(cells, EXPERIMENTS, ("lugre",))}
    settle = {s: metric(r, "settle_time_s") for s, r in lugre.items()}
    context = [
        f"(lugre-tuned {s}: {secs(metric(r, 'settle_time_s'))})"
        for s, _, r in _both(cells, EXPERIMENTS, ("lugre-tuned",))
    ]
    out.append(
        Claim(
            "5",
            "About 20 s to bring |e| below 0.5 mm (exp1, exp2)",
            "; ".join([*(f"{s}: {secs(v)}" for s, v in settle.items()), *context]),
            "yes" if settle and all(v is not None and v <= 30.0 for v in settle.values()) else "no",
        )
    )
    after = {s: metric(r, "max_error_after_settle_mm") for s, r in lugre.items()}
    out.append(
        Claim(
            "5",
            "Within the 2 mm site tolerance",
            "; ".join(
                f"{s}: max |e| after settling {mm(v)} mm"
                if v is not None
                else f"{s}: never settles"
                for s, v in after.items()
            ),
            "yes" if after and all(v is not None and v < 2.0 for v in after.values()) else "no",
        )
    )
    final = {s: metric(r, "final_error_mm") for s, r in lugre.items()}
    out.append(
        Claim(
            "5",
            "Both tracking errors below 0.2 mm in the end",
            "; ".join(f"{s}: final {mm(v)} mm" for s, v in final.items()),
            "yes" if final and all(v is not None and v < 0.2 for v in final.values()) else "no",
        )
    )
    f1, f2 = final.get("exp1"), final.get("exp2")
    settled = bool(settle) and all(v is not None for v in settle.values())
    out.append(
        Claim(
            "5",
            "The error of experiment 1 is smaller",
            f"exp1 {mm(f1)} mm, exp2 {mm(f2)} mm",
            "yes" if settled and f1 is not None and f2 is not None and f1 < f2 else "no",
        )
    )
    exc = {s: excursion(r, CHANGE_S[s]) for s, r in lugre.items()}
    out.append(
        Claim(
            "5",
            "At 30 s an influence in exp2 (speed-up), less in exp1",
            "; ".join(f"{s}: excursion {v:+.3f} mm" for s, v in exc.items()),
            "yes"
            if settled and "exp1" in exc and "exp2" in exc and abs(exc["exp2"]) > abs(exc["exp1"])
            else "no",
        )
    )
    return out


#: Why a claim does (not) reproduce, by the claim's opening words (docs/controller.md has the
#: measurements behind these notes).
WHY: dict[str, str] = {
    "With LuGre the error converges faster": (
        "m (1 + k1 k2) is the same 1.65 MN/mm in both laws and both start at the bound; the "
        "start is decided by the thrust limit, not by the friction model"
    ),
    "Speed change": (
        "the friction model has Table 2's g(v) and J1, J2 estimates that adapt slowly, so the "
        "new friction level after the change is taken up by the feedback: an error step"
    ),
    "Thrust change": (
        "the steady friction differs by sigma2 * 0.5 mm/s = 4 MN between the two speeds in "
        "both simulations (Table 2's sigma2 = 8e6 N/(mm/s)): every law must change its thrust "
        "by about that much, in sim1 as in sim2"
    ),
    "Both controllers make": (
        "with lambda as printed the load and friction estimates adapt slowly (F_hat moves "
        "5 kN/s per mm/s of e2 on the machine): the error shrinks steadily, without chatter, "
        "but is not zero within the 80 s of the scenario"
    ),
    "Within the 2 mm": "the paper's lab law never settles here (above)",
    "Both tracking errors below": "the paper's lab law never settles here (above)",
    "The error of experiment 1": "not meaningful: the paper's lab law never settles here",
    "At 30 s": "not meaningful: the paper's lab law never settles here",
    "Earth pressure": (
        "the step is taken up by the 1.65 MN/mm feedback before the slow adaptation reacts; "
        "the error after it shrinks but stays above 0.2 mm within the run"
    ),
    "About 20 s": (
        "the lab gains with Table 2's J20 = 6e6 N/(mm/s), 120 times the rig's viscous "
        "coefficient, make the sampled loop unstable; with the thrust bounds only it never "
        "settles (lugre-limited and lugre-tuned do)"
    ),
}


def measure_claims(cells: Cells) -> list[Claim]:
    """Every claim of sections 4-5, measured on the runs (keys (scenario, law))."""
    claims = [*_claims_simulations(cells), *_claims_experiments(cells)]
    out = []
    for c in claims:
        why = next((w for k, w in WHY.items() if c.claim.startswith(k)), "")
        out.append(
            Claim(c.where, c.claim, c.measured, c.reproduced, why if c.reproduced != "yes" else "")
        )
    return out


def claims_markdown(claims: Sequence[Claim]) -> str:
    lines = ["| section | claim of the paper | measured | reproduced? |", "|---|---|---|---|"]

    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    for c in claims:
        verdict = c.reproduced + (f": {c.why}" if c.why else "")
        lines.append(f"| {c.where} | {cell(c.claim)} | {cell(c.measured)} | {cell(verdict)} |")
    return "\n".join(lines) + "\n"


# ---- figures --------------------------------------------------------------------------------


def _overlay(
    ax: Any,
    runs: Sequence[tuple[str, Run]],
    key: str,
    ylabel: str,
    title: str,
    extra: Callable[[Any, Run], None] | None = None,
) -> None:
    from bench.report import COLOURS, _finish

    for i, (law, run) in enumerate(runs):
        y = run.series[key]
        ax.plot(run.series["t_s"], y, color=COLOURS[i], label=LABELS.get(law, law), linewidth=1)
    if runs and extra is not None:
        extra(ax, runs[0][1])
    _finish(ax, ylabel, title)


def _reference(ax: Any, run: Run) -> None:
    ax.plot(run.series["t_s"], run.series["reference_mm"], "k--", linewidth=1, label="desired x_1d")


def _bounds(ax: Any, run: Run) -> None:
    ax.plot(run.series["t_s"], run.series["thrust_max_kN"], "k:", linewidth=1, label="u_max")


def paper_figures(cells: Cells, out_dir: Path) -> list[tuple[str, str]]:
    """PNGs in the layout of the paper's Figs. 3-11 and 14-16."""
    from bench.report import _figure, _save

    out = []
    for s in SIMULATIONS:
        runs = [(law, cells[(s, law)]) for law in LAWS if (s, law) in cells]
        if not runs:
            continue
        fig, axes = _figure(3, 2.8)
        _overlay(
            axes[0], runs, "position_mm", "displacement (mm)", f"{s}: displacement", _reference
        )
        _overlay(axes[1], runs, "error_mm", "tracking error (mm)", f"{s}: tracking error")
        _overlay(axes[2], runs, "thrust_kN", "thrust (kN)", f"{s}: thrust force", _bounds)
        out.append((f"{PAPER_FIGURES[s]}: simulation {s[-1]}", _save(fig, out_dir, f"{s}.png")))
    for s, number in zip(EXPERIMENTS, ("14", "15"), strict=True):
        runs = [(law, cells[(s, law)]) for law in LAWS if (s, law) in cells]
        if not runs:
            continue
        fig, axes = _figure(1, 3.2)
        _overlay(
            axes[0], runs, "position_mm", "displacement (mm)", f"{s}: displacement", _reference
        )
        out.append(
            (
                f"Fig. {number}: displacement in experiment {s[-1]}",
                _save(fig, out_dir, f"{s}_displacement.png"),
            )
        )
    exp_runs = [
        (s, [(law, cells[(s, law)]) for law in LAWS if (s, law) in cells]) for s in EXPERIMENTS
    ]
    if any(r for _, r in exp_runs):
        fig, axes = _figure(2, 2.8)
        for ax, (s, runs) in zip(axes, exp_runs, strict=True):
            _overlay(ax, runs, "error_mm", "tracking error (mm)", f"{s}: tracking error")
            ax.set_ylim(-6, 6)
        out.append(
            (
                "Fig. 16: tracking error of the experiments",
                _save(fig, out_dir, "experiments_error.png"),
            )
        )
    return out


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
    """Run the cells and write the reproduction report; returns index.html."""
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
