"""The measured tables of docs/controller.md and docs/hil.md, from real ``bench run`` cells.

    python -m tests.controller.tables readings DIR    # eq. 16/20 readings x the five scenarios
    python -m tests.controller.tables perturbed DIR   # every controller on perturbed plants

Each cell is ``python -m bench run <scenario file> --controller C`` (lockstep, virtual bus, the
rig emulator), judged by the bench. Readings: a copy of the shipped controller config with the law
table's ``reading`` changed and Table 2's initial values as printed (``estimates =
"table2-values"``; thrust bounds only, as ``lugre``), given as the scenario's
``controller_datasheet``. Perturbed plants: the scenario's ``[rig.perturb]`` (or its soil load
times 1.25), while the controller keeps its shipped datasheet.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.scenario.load import load_scenario

RERUN = os.environ.get("TABLES_RERUN", "1") != "0"

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ("exp1", "exp2", "sim1", "sim2", "sim3")
READINGS = ("printed", "lambda-m-si", "lambda-m-mm", "errors-in-mm")
CONTROLLERS = ("lugre", "baseline", "lugre-tuned", "lugre-limited", "baseline-limited", "pid")
#: name -> (dotted rig-file key for [rig.perturb], factor) or ("load", factor)
PERTURBATIONS = {
    "nominal": None,
    "sigma2 x0.5": ("friction.sigma2_N_s_per_m", 0.5),
    "F_S x1.3": ("friction.stiction_force_N", 1.3),
    "mass x2": ("rig.mass_kg", 2.0),
    "load +25 %": ("load", 1.25),
}


def run_cell(scenario_path: Path, controller: str, out: Path) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "bench",
        "run",
        str(scenario_path),
        "--controller",
        controller,
        "--out",
        str(out),
        "--no-rrd",
        "--no-report",
        "--quiet",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=ROOT)
    summary = out / "summary.json"
    if not summary.is_file():
        return {"error": done.stderr.strip().splitlines()[-1:]}
    return json.loads(summary.read_text())


def _cell_text(summary: dict, folder: Path | None = None) -> str:
    """verdict: settle, final |e|, switches between the bounds of the thrust actually commanded
    (``ThrustCmd``, decoded from the CAN log by :func:`bench.record.export.load_series`)."""
    if "error" in summary:
        return f"error {summary['error']}"
    m = summary["metrics"]
    settle = "never" if m["settle_time_s"] is None else f"{m['settle_time_s']:.2f} s"
    final = m["final_error_mm"]
    verdict = summary.get("outcome", summary.get("verdict"))
    switches = m["bound_switches"]
    if folder is not None:
        from bench.record.export import load_series

        sat = load_series(folder)["saturation"]
        at = sat[np.isfinite(sat) & (sat > 0)]
        switches = int(np.count_nonzero(np.diff(at) != 0)) if at.size else 0
    missed = summary.get("frames", {}).get("missed_steps", 0)
    lost = f", {missed} missed steps" if missed else ""
    return f"{verdict}: {settle}, {final:.3g} mm, {switches} sw{lost}"


def _cell(scenario_path: Path, controller: str, out: Path, rerun: bool) -> str:
    if rerun or not (out / "summary.json").is_file():
        summary = run_cell(scenario_path, controller, out)
    else:
        summary = json.loads((out / "summary.json").read_text())
    return _cell_text(summary, out if (out / "can.log").is_file() else None)


def readings(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    print("| law | reading | " + " | ".join(SCENARIOS) + " |")
    print("|---|---|" + "---|" * len(SCENARIOS))
    for law in ("lugre", "baseline"):
        for reading in READINGS:
            row = []
            for name in SCENARIOS:
                sc = load_scenario(name)
                cfg_text = (ROOT / "controller" / "configs" / f"{sc.rig}.toml").read_text()
                section = cfg_text.index(f"[laws.{law}]")
                head, tail = cfg_text[:section], cfg_text[section:]
                tail = tail.replace('reading = "errors-in-mm"', f'reading = "{reading}"', 1)
                # the readings table keeps Table 2's initial values as printed (docs/controller.md)
                tail = tail.replace('estimates = "table2-ratios"', 'estimates = "table2-values"', 1)
                cfg = out / f"{sc.rig}_{law}_{reading}.toml"
                cfg.write_text(head + tail)
                path = out / f"{name}_{law}_{reading}.toml"
                path.write_text(replace(sc, controller_datasheet=str(cfg)).to_toml())
                row.append(_cell(path, law, out / "runs" / path.stem, RERUN))
            print(f"| {law} | {reading} | " + " | ".join(row) + " |", flush=True)


def perturbed(out: Path, controllers: tuple[str, ...] = CONTROLLERS) -> None:
    out.mkdir(parents=True, exist_ok=True)
    print("| controller | plant | " + " | ".join(SCENARIOS) + " |")
    print("|---|---|" + "---|" * len(SCENARIOS))
    for controller in controllers:
        for plant, change in PERTURBATIONS.items():
            row = []
            for name in SCENARIOS:
                sc = load_scenario(name)
                if change is not None and change[0] != "load":
                    sc = replace(sc, rig_perturb={change[0]: change[1]})
                text = sc.to_toml()
                if change is not None and change[0] == "load":
                    text = re.sub(
                        r"^(force_kN = )([-+0-9.eE]+)",
                        lambda m: f"{m.group(1)}{float(m.group(2)) * 1.25!r}",
                        text,
                        flags=re.MULTILINE,
                    )
                tag = plant.replace(" ", "").replace("%", "pc").replace("+", "p")
                path = out / f"{name}_{tag}.toml"
                path.write_text(text)
                row.append(
                    _cell(path, controller, out / "runs" / f"{path.stem}_{controller}", RERUN)
                )
            print(f"| {controller} | {plant} | " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":  # pragma: no cover - prints the documentation's tables
    what, folder = sys.argv[1], Path(sys.argv[2])
    if what == "readings":
        readings(folder)
    else:
        perturbed(folder, tuple(sys.argv[3].split(",")) if len(sys.argv) > 3 else CONTROLLERS)
