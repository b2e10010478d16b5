"""The claims of the paper's sections 4-5, each measured on the runs: *claim | measured |
reproduced?*, and why a claim does not reproduce.

The cells are the paper's scenarios (sim1-3 on the machine of Table 2, exp1-2 on the lab rig)
run with its two laws and ``lugre-tuned``; :func:`measure_claims` is a pure function of their
series, so nothing in the table is typed in.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from bench.record.run_data import Run
from bench.report.claim_measures import (
    bound_switches_after,
    excursion,
    first_within,
    load_step_s,
    mean_abs_error,
    metric,
    mm,
    saturated_at_start,
    secs,
)

SIMULATIONS = ("sim1", "sim2", "sim3")
EXPERIMENTS = ("exp1", "exp2")
SCENARIOS = (*SIMULATIONS, *EXPERIMENTS)
LAWS = ("lugre", "baseline", "lugre-tuned")
Cells = Mapping[tuple[str, str], Run]


def change_s(run: Run) -> float:
    """When the operator's speed changes in ``run`` (its scenario's second set-point)."""
    speeds = run.scenario.speeds
    return speeds[1].at_s if len(speeds) > 1 else float("nan")


def end_s(run: Run) -> float:
    return float(run.scenario.duration_s)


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
        c, t_end = change_s(r), end_s(r)
        mid, end = mean_abs_error(r, c + 5.0, c + 10.0), mean_abs_error(r, t_end - 5.0, t_end)
        conv[(s, law)] = (mid, end, bound_switches_after(r, 10.0), c, t_end)
    shrinking = [end < mid and sw == 0 for mid, end, sw, _, _ in conv.values()]
    zero = [end < 0.2 for _, end, _, _, _ in conv.values()]  # the scenarios' final_error_mm_max
    out.append(
        Claim(
            "4, sim1-2",
            "Both controllers make the tracking error converge to zero",
            "; ".join(
                f"{s} {law}: mean |e| {mid:.3f} mm ({c + 5:.0f}-{c + 10:.0f} s) -> {end:.3f} mm "
                f"({t_end - 5:.0f}-{t_end:.0f} s), {sw} bound switches after 10 s"
                for (s, law), (mid, end, sw, c, t_end) in conv.items()
            ),
            "yes"
            if shrinking and all(shrinking) and all(zero)
            else ("partly" if shrinking and all(shrinking) else "no"),
        )
    )
    exc = {(s, law): excursion(r, change_s(r)) for s, law, r in runs}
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
    du = {(s, law): excursion(r, change_s(r), "thrust_kN") for s, law, r in runs}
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
        final3[law] = mean_abs_error(r, end_s(r) - 5.0, end_s(r))
    ok3 = "lugre" in exc3 and "baseline" in exc3 and abs(exc3["lugre"]) < abs(exc3["baseline"])
    out.append(
        Claim(
            "4, sim3",
            "Earth pressure 4 -> 5 MN at 40 mm: little effect with LuGre, a transient "
            "without; both track asymptotically",
            "; ".join(
                f"{law}: excursion {exc3[law]:+.3f} mm, mean |e| over the last 5 s "
                f"{final3[law]:.3f} mm"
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
    after = {s: metric(r, "max_error_after_first_settle_mm") for s, r in lugre.items()}
    out.append(
        Claim(
            "5",
            "Within the 2 mm site tolerance",
            "; ".join(
                f"{s}: max |e| after it first came within 0.5 mm {mm(v)} mm"
                if v is not None
                else f"{s}: never within 0.5 mm"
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
    exc = {s: excursion(r, change_s(r)) for s, r in lugre.items()}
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
    "Within the 2 mm": (
        "the paper's lab law leaves the 2 mm band after it first came within 0.5 mm "
        "(docs/controller.md, 'The lab reading')"
    ),
    "Both tracking errors below": (
        "the paper's lab law ends above 0.2 mm here (docs/controller.md, 'The lab reading')"
    ),
    "The error of experiment 1": (
        "exp1's speed-down to 0.33 mm/s leaves an offset of about 0.35 mm that the adaptation "
        "(lambda = 1000) takes down only slowly (mean |e| 0.25, 0.15, 0.12 mm over 30-40, "
        "50-55, 55-60 s), while exp2's speed-up to 1 mm/s is at 0.000 mm from 50 s: on this "
        "rig the low-speed end is the slower one, the opposite of the paper's guess"
    ),
    "At 30 s": ("the speed change moves the error of exp1 at least as much as that of exp2 here"),
    "Earth pressure": (
        "the step is taken up by the 1.65 MN/mm feedback before the slow adaptation reacts; "
        "the error after it shrinks but stays above 0.2 mm within the run"
    ),
    "About 20 s": (
        "the paper's lab law does not settle (|e| < 0.5 mm to the end, 5 s dwell) within 30 s "
        "here; with Table 2's values as printed (J20 = 6e6 N/(mm/s), 120 times the rig's "
        "viscous coefficient) the sampled loop is unstable (docs/controller.md, 'The lab reading')"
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
