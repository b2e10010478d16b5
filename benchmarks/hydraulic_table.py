"""What the hydraulic rigs change for the controllers: every controller on every scenario, a table.

    python benchmarks/hydraulic_table.py --out DIR            # run the campaigns, print the table
    python benchmarks/hydraulic_table.py --out DIR --table    # only tabulate what DIR holds

Writes hydraulic copies of the built-in scenarios into ``DIR/scenarios`` (``exp1``, ``exp2`` on
``lab-hydraulic``, ``sim1``-``sim3`` on ``machine-hydraulic``: only ``rig`` changes and the
controller keeps the datasheet of the rig family) and an ideal-rig copy of ``creep-hydraulic``,
then runs three campaigns one cell at a time (``bench campaign --workers 1``, lockstep, virtual
bus, seed 0, no rerun recording): the ideal rigs, the hydraulic rigs, and ``creep-hydraulic`` on a
plant perturbed to where the friction itself stick-slips (sigma2 x 0.1, air-laden hoses of 10 L at
0.1 GPa: the boundary of docs/rig.md). Each run's ``can.log`` is decoded by ``bench export``.

Columns: the verdict, settle time (s), final error (mm) and bound switches from the run's
``summary.json``; *chatter*, the RMS step-to-step change of the commanded thrust pressure after
10 s (MPa); *stuck*, the share of steps after 10 s with the emulator's true speed below 2 µm/s;
*slips*, the stick-slip cycles after 10 s (a stick below 2 µm/s, then a slip above 10 µm/s and
above 1.5x the desired speed); *v*, the true speed range after 10 s (mm/s).
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONTROLLERS = ["lugre", "baseline", "lugre-limited", "baseline-limited", "lugre-tuned", "pid"]
HYDRAULIC = {"exp1": "lab", "exp2": "lab", "sim1": "machine", "sim2": "machine", "sim3": "machine"}
AFTER_S = 10.0
STUCK_MM_PER_S = 2e-3
SLIP_MM_PER_S = 10e-3
#: the perturbation where the friction stick-slips at 0.05 mm/s (docs/rig.md, stick-slip boundary)
STICK_SLIP_PERTURB = {
    "friction.sigma2_N_s_per_m": 0.1,
    "hydraulics.hose_bulk_modulus_Pa": 0.2,
    "hydraulics.thrust_hose_volume_m3": 10.0 / 1.5,
    "hydraulics.load_hose_volume_m3": 10.0 / 1.5,
}


def _copy(source: Path, name: str, rig: str, datasheet: str | None) -> str:
    text = source.read_text(encoding="utf-8")
    text = re.sub(r'(?m)^name = ".*"$', f'name = "{name}"', text, count=1)
    line = f'rig = "{rig}"' + (f'\ncontroller_datasheet = "{datasheet}"' if datasheet else "")
    return re.sub(r'(?m)^rig = ".*"$', line, text, count=1)


def prepare(out: Path) -> list[Path]:
    """Scenario copies and the three campaign files; returns the campaign files."""
    scen = out / "scenarios"
    scen.mkdir(parents=True, exist_ok=True)
    builtin = ROOT / "bench" / "scenario" / "builtin"
    for name, family in HYDRAULIC.items():
        (scen / f"{name}-hydraulic.toml").write_text(
            _copy(builtin / f"{name}.toml", f"{name}-hydraulic", f"{family}-hydraulic", family)
        )
    creep = builtin / "creep-hydraulic.toml"
    (scen / "creep-ideal.toml").write_text(_copy(creep, "creep-ideal", "lab", None))
    (scen / "creep-hydraulic.toml").write_text(creep.read_text(encoding="utf-8"))
    controllers = ", ".join(f'"{c}"' for c in CONTROLLERS)
    ideal = ", ".join(f'"{n}"' for n in ["exp1", "exp2", "sim1", "sim2", "sim3"])
    hyd = ", ".join(f'"scenarios/{n}-hydraulic.toml"' for n in HYDRAULIC)
    perturb = "\n".join(f'"{k}" = {v!r}' for k, v in STICK_SLIP_PERTURB.items())
    files = {
        "ideal": f'scenarios = [{ideal}, "scenarios/creep-ideal.toml"]',
        "hydraulic": f'scenarios = [{hyd}, "scenarios/creep-hydraulic.toml"]',
        "stickslip": 'scenarios = ["scenarios/creep-hydraulic.toml"]\n\n[[perturb]]\n'
        f'name = "stick-slip"\n{perturb}',
    }
    paths = []
    for name, scenarios in files.items():
        path = out / f"{name}.toml"
        head = f'name = "{name}"\n'
        body = f'controllers = [{controllers}]\nbus = "virtual"\nmode = "lockstep"\nrrd = false\n'
        path.write_text(head + body + scenarios + "\n")
        paths.append(path)
    return paths


def run(out: Path, files: list[Path]) -> None:
    env = dict(os.environ, CI="1", PYTHONPATH=str(ROOT))
    for f in files:
        folder = out / f.stem
        cmd = [sys.executable, "-m", "bench", "campaign", str(f), "--out", str(folder)]
        cmd += ["--workers", "1", "--quiet"] + (["--resume"] if folder.exists() else [])
        print("+", " ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, env=env, check=False)


def _series(run: Path) -> dict[str, np.ndarray]:
    target = run / "series.csv"
    if not target.exists():
        env = dict(os.environ, CI="1", PYTHONPATH=str(ROOT))
        cmd = [sys.executable, "-m", "bench", "export", str(run), "-o", str(target)]
        subprocess.run(cmd, env=env, check=True, capture_output=True)
    with target.open() as fh:
        rows = list(csv.DictReader(fh))
    keys = ["t_s", "thrust_pressure_MPa", "truth_velocity_mm_per_s", "desired_speed_mm_per_s"]
    return {k: np.array([float(r[k] or "nan") for r in rows]) for k in keys}


def motion(s: dict[str, np.ndarray]) -> dict[str, float]:
    """chatter, stuck share, stick-slip cycles and speed range after ``AFTER_S``."""
    late = s["t_s"] >= AFTER_S
    cmd = s["thrust_pressure_MPa"][late]
    v = s["truth_velocity_mm_per_s"][late]
    desired = np.abs(s["desired_speed_mm_per_s"][late])
    speed = np.abs(v)
    slips = 0
    stuck = False
    for vi, di in zip(speed, desired, strict=True):
        if vi < STUCK_MM_PER_S:
            stuck = True
        elif stuck and vi > max(SLIP_MM_PER_S, 1.5 * di):
            slips += 1
            stuck = False
    return {
        "chatter": float(np.sqrt(np.mean(np.diff(cmd) ** 2))) if cmd.size > 1 else float("nan"),
        "stuck": float(np.mean(speed < STUCK_MM_PER_S)),
        "slips": float(slips),
        "vmin": float(np.min(v)),
        "vmax": float(np.max(v)),
    }


def _fmt(value: str, digits: int) -> str:
    return "-" if value in ("", "nan", "None") else f"{float(value):.{digits}f}"


def _cells(out: Path, camp: str) -> dict[tuple[str, str], tuple[dict[str, str], dict[str, float]]]:
    """(scenario family, controller) -> (results row, motion figures) of one campaign."""
    results = out / camp / "results.csv"
    if not results.exists():
        return {}
    with results.open() as fh:
        rows = list(csv.DictReader(fh))
    family = {f"{n}-hydraulic": n for n in HYDRAULIC} | {"creep-ideal": "creep-hydraulic"}
    return {
        (family.get(r["scenario"], r["scenario"]), r["controller"]): (
            r,
            motion(_series(out / camp / r["run_folder"])),
        )
        for r in rows
    }


def _verdict(r: dict[str, str], m: dict[str, float], slips: bool) -> str:
    text = (
        f"{r['outcome']}, {_fmt(r['settle_time_s'], 1)}, {_fmt(r['final_error_mm'], 3)}, "
        f"{_fmt(r['bound_switches'], 0)}, {m['chatter']:.2f}"
    )
    if slips:
        text += f" | {m['stuck']:.0%}, {m['slips']:.0f}, {m['vmin']:.2f}…{m['vmax']:.2f}"
    return text


def table(out: Path) -> str:
    """The two markdown tables of docs/rig.md: ideal beside hydraulic, and the stick-slip plant."""
    ideal, hydraulic, soft = (_cells(out, c) for c in ("ideal", "hydraulic", "stickslip"))
    lines = [
        "| scenario | law | ideal: verdict, settle s, final mm, bound sw., chatter MPa "
        "| ideal: stuck, slips, v mm/s "
        "| hydraulic: verdict, settle s, final mm, bound sw., chatter MPa "
        "| hydraulic: stuck, slips, v mm/s |",
        "|---|---|---|---|---|---|",
    ]
    for key, (r, m) in hydraulic.items():
        left = _verdict(*ideal[key], slips=True) if key in ideal else "- | -"
        lines.append(f"| {key[0]} | `{key[1]}` | {left} | {_verdict(r, m, slips=True)} |")
    if soft:
        lines += [
            "",
            "| scenario (stick-slip plant) | law | verdict, settle s, final mm, bound sw., "
            "chatter MPa | stuck, slips, v mm/s |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {key[0]} | `{key[1]}` | {_verdict(r, m, slips=True)} |"
            for key, (r, m) in soft.items()
        ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder of the campaigns")
    parser.add_argument("--table", action="store_true", help="only tabulate DIR")
    args = parser.parse_args(argv)
    out = args.out.resolve()
    if not args.table:
        run(out, prepare(out))
    print(table(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
