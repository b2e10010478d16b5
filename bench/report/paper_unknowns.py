"""What the paper does not give, and this project chose: each choice with its value and the one
alternative that matters most, as scenario variants a reproduction runs beside the originals.

The paper gives no thrust bound for the machine, no horizon or change time for its simulations,
and no friction for its lab rig. :data:`UNKNOWNS` names each choice, what was chosen, and an
alternative; :func:`variant` turns a built-in scenario into the alternative's scenario (and, where
the choice is part of the controller's datasheet too, a datasheet file beside it). A
reproduction runs both and shows which claims change their verdict (:mod:`bench.report.reproduce`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from bench.scenario.load import load_scenario
from bench.scenario.model import Scenario, SpeedChange
from controller.cli import datasheet_path


@dataclass(frozen=True)
class Unknown:
    """One choice of this project where the paper is silent.

    :param key: short name (a folder name of the variant's runs).
    :param what: the quantity.
    :param chosen: the value the built-in scenarios and rigs use.
    :param alternative: the value the variant runs.
    :param scenarios: the built-in scenarios the choice acts on.
    """

    key: str
    what: str
    chosen: str
    alternative: str
    scenarios: tuple[str, ...]


#: u_max of the machine: 25 MN instead of 27.5 MN (16 x 250 mm at 31.83 instead of 35 MPa).
MACHINE_PRESSURE_ALT_PA = 35.0e6 * 25.0 / 27.49
#: the simulations' horizon and speed change: 200 s with the change at 100 s instead of 80 / 40 s.
HORIZON_ALT_S = 200.0
#: the lab rig's friction (F_C, F_S, sigma2) 1.5 times the emulator's.
LAB_FRICTION_ALT = 1.5

UNKNOWNS: tuple[Unknown, ...] = (
    Unknown(
        "machine-umax",
        "the machine's thrust bound u_max",
        "27.5 MN (16 cylinders of 250 mm at 35 MPa)",
        "25 MN (the same cylinders at 31.8 MPa)",
        ("sim1", "sim2", "sim3"),
    ),
    Unknown(
        "sim-horizon",
        "the simulations' horizon and speed change",
        "80 s, the speed change at 40 s",
        f"{HORIZON_ALT_S:.0f} s, the speed change at {HORIZON_ALT_S / 2:.0f} s",
        ("sim1", "sim2", "sim3"),
    ),
    Unknown(
        "lab-friction",
        "the lab rig's friction (emulator)",
        "F_C 45 kN, F_S 60 kN, sigma2 50 kN per mm/s (about a quarter of the lab thrust)",
        f"all three x{LAB_FRICTION_ALT:g} (the controller's datasheet unchanged)",
        ("exp1", "exp2"),
    ),
)


def _machine_umax(scenario: Scenario, folder: Path) -> Scenario:
    datasheet = datasheet_path("machine").read_text(encoding="utf-8")
    line = "thrust_pressure_max_Pa = 35.0e6"
    if line not in datasheet:
        raise ValueError(f"the machine datasheet has no line {line!r}")
    path = folder / "machine-umax-datasheet.toml"
    path.write_text(
        datasheet.replace(line, f"thrust_pressure_max_Pa = {MACHINE_PRESSURE_ALT_PA!r}"),
        encoding="utf-8",
    )
    perturb = dict(scenario.rig_perturb)
    perturb["thrust.thrust_pressure_max_Pa"] = MACHINE_PRESSURE_ALT_PA / 35.0e6
    return dataclasses.replace(
        scenario, controller_datasheet=str(path.resolve()), rig_perturb=perturb
    )


def _horizon(scenario: Scenario, folder: Path) -> Scenario:
    change = HORIZON_ALT_S / 2
    speeds = tuple(
        SpeedChange(0.0 if s.at_s == 0.0 else change, s.mm_per_s) for s in scenario.speeds
    )
    return dataclasses.replace(scenario, duration_s=HORIZON_ALT_S, speeds=speeds)


def _lab_friction(scenario: Scenario, folder: Path) -> Scenario:
    perturb = dict(scenario.rig_perturb)
    for key in (
        "friction.coulomb_force_N",
        "friction.stiction_force_N",
        "friction.sigma2_N_s_per_m",
    ):
        perturb[key] = LAB_FRICTION_ALT
    return dataclasses.replace(scenario, rig_perturb=perturb)


_VARIANTS = {"machine-umax": _machine_umax, "sim-horizon": _horizon, "lab-friction": _lab_friction}


def variant(unknown: Unknown, scenario: str, folder: Path) -> Path:
    """Write the alternative of ``scenario`` under ``unknown`` into ``folder``; its path."""
    folder.mkdir(parents=True, exist_ok=True)
    changed = _VARIANTS[unknown.key](load_scenario(scenario), folder)
    path = folder / f"{scenario}_{unknown.key}.toml"
    path.write_text(changed.to_toml(), encoding="utf-8")
    return path
