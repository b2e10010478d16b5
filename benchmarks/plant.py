"""Benchmark of the plant integrator: 60 s of the lab rig at 80 ms steps, beside scipy Radau.

Runs ``rig_emulator.reference.scenario_lab_60s`` (start from rest, sliding with per-step command
ripple, stick-slip, a load step, reversal, stop) with ``rig_emulator.plant.advance`` and with
``solve_ivp(method="Radau", rtol=1e-10)`` in the same process, and prints wall time, real-time
factor, the speed ratio and the maximum position error. Also the machine (Table 2), 60 s.

    python benchmarks/plant.py [--repeat N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig_emulator.reference import Command, run_plant, run_radau, scenario_lab_60s

from rig_emulator import plant
from rig_emulator.params import RigParams, load_rig

PERIOD_S = 0.08
TARGET_RTF = 1000.0
TARGET_ERR_M = 1e-6


def machine_60s(p: RigParams) -> list[Command]:
    """60 s of the machine: break-away, ~1 mm/s with ripple, earth pressure 4 -> 5 MN at 30 s."""
    rng = np.random.default_rng(11)
    area = p.piston_area_m2 * p.cylinder_count
    out = []
    for k in range(round(60.0 / PERIOD_S)):
        t = k * PERIOD_S
        load = 4e6 if t < 30.0 else 5e6
        force = load + (
            0.9 * p.stiction_force_N * t / 2.0
            if t < 2.0
            else p.steady_friction_N(1e-3) + 2e5 * rng.standard_normal()
        )
        out.append(Command(force / area, load, p.all_groups_mask))
    return out


def _count_substeps(p: RigParams, commands: list[Command], x0: float) -> int:
    calls = 0
    original = plant._step

    def counting(*args: object) -> tuple[float, float, float, float]:
        nonlocal calls
        calls += 1
        return original(*args)  # type: ignore[arg-type]

    plant._step = counting  # type: ignore[assignment]
    try:
        run_plant(p, commands, PERIOD_S, x0)
    finally:
        plant._step = original  # type: ignore[assignment]
    return calls


def bench(name: str, p: RigParams, commands: list[Command], x0: float, repeat: int) -> bool:
    duration = len(commands) * PERIOD_S
    times = []
    ours = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        ours = run_plant(p, commands, PERIOD_S, x0)
        times.append(time.perf_counter() - t0)
    t_ours = min(times)
    t0 = time.perf_counter()
    ref = run_radau(p, commands, PERIOD_S, x0, rtol=1e-10)
    t_ref = time.perf_counter() - t0
    assert ours is not None
    err = float(np.max(np.abs(ours[:, 1] - ref[:, 1])))
    err_z = float(np.max(np.abs(ours[:, 3] - ref[:, 3])))
    substeps = _count_substeps(p, commands, x0)
    rtf = duration / t_ours
    print(f"{name}: {duration:.0f} s simulated, {len(commands)} steps of {PERIOD_S * 1e3:.0f} ms")
    print(
        f"  plant.advance : {t_ours * 1e3:8.1f} ms (best of {repeat})  real-time x{rtf:,.0f}  "
        f"{substeps} substeps ({substeps / len(commands):.1f}/step)"
    )
    print(
        f"  Radau 1e-10   : {t_ref * 1e3:8.1f} ms                real-time x{duration / t_ref:,.1f}"
    )
    print(f"  ratio         : advance is {t_ref / t_ours:,.0f}x faster than Radau")
    print(f"  max |x - x_Radau| = {err * 1e9:.2f} nm, max |z - z_Radau| = {err_z * 1e9:.3f} nm")
    ok = rtf >= TARGET_RTF and err <= TARGET_ERR_M
    print(f"  target (>= {TARGET_RTF:.0f}x real time, <= 1 um): {'met' if ok else 'NOT met'}")
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="timed repetitions (best is kept)")
    args = parser.parse_args(argv)
    lab = load_rig("lab")
    ok = bench("lab rig", lab, scenario_lab_60s(lab, PERIOD_S), 0.1995, args.repeat)
    machine = load_rig("machine")
    bench("machine", machine, machine_60s(machine), 0.1, args.repeat)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
