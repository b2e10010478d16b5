"""Write the plant's golden files in tests/rig_emulator/golden/ (the tests need no scipy).

    python benchmarks/plant_golden.py radau   # the Radau (rtol 1e-10) references, ~2-4 min
    python benchmarks/plant_golden.py ideal   # the ideal plant's own trajectories

``radau_reference.npz``: for every case of ``tests/rig_emulator/reference.radau_cases`` its
commands, start position and the Radau states at every step boundary (t, x, v, z, p_thrust,
p_load). ``tests/rig_emulator/test_integrator.py`` runs the plant on the same commands and
compares. Regenerate after changing a case or the plant's equations (not its integrator).

``ideal_plant.npz``: the ideal plant's exact trajectories, which
``tests/rig_emulator/test_ideal_golden.py`` requires bit for bit. They were recorded before the
hydraulic model existed; regenerate only for a deliberate change of the ideal plant.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig_emulator.params import load_rig  # noqa: E402
from tests.rig_emulator import reference as ref  # noqa: E402
from tests.rig_emulator.test_ideal_golden import run_case  # noqa: E402

GOLDEN = ROOT / "tests" / "rig_emulator" / "golden"


def write_radau(path: Path) -> None:
    out: dict[str, np.ndarray] = {}
    for name, (params, commands, x0) in ref.radau_cases().items():
        t0 = time.perf_counter()
        rows = ref.run_radau(params, commands, ref.PERIOD_S, x0, rtol=1e-10)
        out[f"{name}_commands"] = ref.commands_array(commands)
        out[f"{name}_x0"] = np.array(x0)
        out[f"{name}_radau"] = rows
        print(f"{name}: {len(commands)} steps, Radau {time.perf_counter() - t0:.1f} s")
    np.savez_compressed(path, **out)  # type: ignore[arg-type]


def ideal_commands() -> dict[str, tuple[np.ndarray, float]]:
    """Rows (set-point Pa, load N, mask, retract lock m or NaN, dt s) and x0 of each ideal case."""
    nan = float("nan")
    p_s = ref.PERIOD_S
    lab, machine = load_rig("lab"), load_rig("machine")

    def rows(commands: list[ref.Command]) -> list[tuple[float, ...]]:
        return [
            (c.thrust_pressure_setpoint_Pa, c.load_force_N, c.group_mask, nan, p_s)
            for c in commands
        ]

    a = lab.piston_area_m2
    stops = (
        [((300e3 + 200e3) / a, 300e3, 1, nan, p_s)] * 40
        + [(100e3 / a, 300e3, 1, nan, p_s)] * 20
        + [(100e3 / a, 300e3, 1, 0.4985, 0.037 if k % 2 else p_s) for k in range(20)]
        + [((300e3 + 80e3) / a, 300e3, 1, nan, p_s)] * 30
        + [(0.0, 500e3, 1, nan, p_s)] * 30
    )
    am = machine.piston_area_m2
    groups = (
        [((4e6 + 9e6) / (am * 16), 4e6, 15, nan, p_s)] * 50
        + [((4e6 + 9e6) / (am * 7), 4e6, 3, nan, p_s)] * 30
        + [(50e6, 4e6, 8, nan, p_s)] * 20
        + [(0.0, 8e6, 15, nan, p_s)] * 60
    )
    cases = {
        "lab_60s": (rows(ref.scenario_lab_60s(lab, p_s)), 0.1995),
        "machine_60s": (rows(ref.machine_commands(machine, 60.0, 11, 2.0, 30.0)), 0.1),
        "lab_stops": (stops, 0.495),
        "machine_groups": (groups, 0.005),
        "lab_underdamped": (rows(ref.underdamped_commands(lab)), 0.2),
    }
    return {k: (np.array(v, dtype=float), x0) for k, (v, x0) in cases.items()}


def write_ideal(path: Path) -> None:
    out: dict[str, np.ndarray] = {}
    for name, (commands, x0) in ideal_commands().items():
        out[f"{name}_commands"] = commands
        out[f"{name}_x0"] = np.array(x0)
        out[f"{name}_states"] = run_case(name, commands, x0)
    np.savez_compressed(path, **out)  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("which", choices=("radau", "ideal"))
    parser.add_argument("--out", type=Path, default=None, help="file to write (default: golden/)")
    args = parser.parse_args(argv)
    if args.which == "radau":
        write_radau(args.out or GOLDEN / "radau_reference.npz")
    else:
        write_ideal(args.out or GOLDEN / "ideal_plant.npz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
