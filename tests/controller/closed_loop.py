"""Lockstep closed loop of a controller configuration on the in-process plant (test helper).

Tests may import the emulator's plant (controller code may not): on each step k the encoder
position (rounded to 0.005 mm counts) goes into :class:`controller.loop.ControlLoop`, whose valve
set-point the plant then holds for one period. The paper's experiments (section 5) and
simulations (section 4) are given as :class:`Scenario`; metrics follow ``bench.run.metrics``
(settle = first time after which |e| < 0.5 mm for good; final = mean |e| over the last 5 s).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.config import RigConfig, load_config
from controller.loop import ControlLoop
from controller.registry import build_loop
from rig_emulator import plant as rig_plant
from rig_emulator.params import RigParams, load_rig

SETTLE_BAND_M = 0.5e-3
FINAL_WINDOW_S = 5.0


@dataclass(frozen=True)
class Scenario:
    """Start position, trajectory start, speed changes (t, m/s) and a load (N or f(plant))."""

    name: str
    rig: str
    start_m: float
    x_d0_m: float
    speeds: tuple[tuple[float, float], ...]
    duration_s: float
    load_N: float | Callable[[rig_plant.PlantState], float] = 300e3


EXP1 = Scenario("exp1", "lab", 0.1995, 0.205, ((0.0, 1e-3), (30.0, 0.33e-3)), 60.0)
EXP2 = Scenario("exp2", "lab", 0.2005, 0.205, ((0.0, 0.5e-3), (30.0, 1e-3)), 60.0)
SIM1 = Scenario("sim1", "machine", 0.0, 0.01, ((0.0, 1e-3), (40.0, 0.5e-3)), 80.0, 4e6)
SIM2 = Scenario("sim2", "machine", 0.0, 0.01, ((0.0, 0.5e-3), (40.0, 1e-3)), 80.0, 4e6)
SIM3 = Scenario(
    "sim3",
    "machine",
    0.0,
    0.01,
    ((0.0, 1e-3),),
    80.0,
    lambda st: 5e6 if st.position_m >= 0.04 else 4e6,
)


@dataclass
class Trace:
    """The time series of one run (SI)."""

    t_s: np.ndarray
    error_m: np.ndarray
    thrust_N: np.ndarray
    velocity_m_per_s: np.ndarray
    saturation: list[str]
    load_estimate_N: np.ndarray
    j2_estimate: np.ndarray
    bristle_m: np.ndarray
    frozen: np.ndarray
    outputs: list = field(default_factory=list, repr=False)

    @property
    def settle_time_s(self) -> float | None:
        outside = np.flatnonzero(np.abs(self.error_m) >= SETTLE_BAND_M)
        if outside.size == 0:
            return float(self.t_s[0])
        if outside[-1] + 1 >= self.t_s.size:
            return None
        return float(self.t_s[outside[-1] + 1])

    @property
    def final_error_m(self) -> float:
        window = self.t_s >= self.t_s[-1] - FINAL_WINDOW_S + 1e-9
        return float(np.mean(np.abs(self.error_m[window])))

    @property
    def bound_switches(self) -> int:
        """Switches between the lower and the upper thrust bound (bang-bang chatter)."""
        at = [s for s in self.saturation if s != "None"]
        return sum(1 for a, b in itertools.pairwise(at) if a != b)

    def ripple_N(self, last_s: float = 20.0) -> float:
        """RMS of the step-to-step thrust change over the last ``last_s`` seconds."""
        window = self.t_s >= self.t_s[-1] - last_s
        du = np.diff(self.thrust_N[window])
        return float(np.sqrt(np.mean(du**2))) if du.size else 0.0


def run(
    law: str,
    scenario: Scenario,
    *,
    config: RigConfig | None = None,
    rig: RigParams | None = None,
    velocity: str | None = None,
    gains: dict | None = None,
    loop: ControlLoop | None = None,
) -> Trace:
    """Run ``law`` (a name or ``module:Class``) through ``scenario`` in lockstep."""
    rp = rig or load_rig(scenario.rig)
    cfg = config or load_config(scenario.rig)
    loop = loop or build_loop(law, cfg, gains=gains, velocity=velocity)
    period = cfg.period_s
    q = rp.encoder_resolution_m
    state = rig_plant.initial_state(rp, scenario.start_m)
    speeds = list(scenario.speeds)
    ls = loop.start(0.0, scenario.x_d0_m, speeds.pop(0)[1])
    n = round(scenario.duration_s / period)
    rows = []
    outs = []
    for k in range(n + 1):
        t = k * period
        while speeds and t + 1e-9 >= speeds[0][0]:
            ls = loop.set_speed(ls, t, speeds.pop(0)[1])
        x_meas = round(state.position_m / q) * q
        ls, out = loop.step(ls, t, x_meas)
        d = out.command.diagnostics
        rows.append(
            (
                t,
                state.position_m - out.reference.x_d_m,
                out.thrust_N,
                out.measurement.velocity_m_per_s,
                d.load_estimate_N,
                d.j2_estimate_N_s_per_m,
                d.bristle_estimate_m,
                d.adaptation_frozen,
            )
        )
        outs.append(out)
        load = scenario.load_N(state) if callable(scenario.load_N) else scenario.load_N
        state = rig_plant.advance(
            rp,
            state,
            thrust_pressure_setpoint_Pa=out.pressure_Pa,
            load_force_N=load,
            group_mask=cfg.group_mask,
            dt_s=period,
        )
    a = np.array(rows, dtype=float)
    return Trace(
        a[:, 0],
        a[:, 1],
        a[:, 2],
        a[:, 3],
        [o.saturation for o in outs],
        a[:, 4],
        a[:, 5],
        a[:, 6],
        a[:, 7].astype(bool),
        outs,
    )


def summary(laws: Sequence[str], scenarios: Sequence[Scenario]) -> list[tuple]:
    """(law, scenario, settle s, final mm, bound switches, ripple kN) for each pair."""
    out = []
    for law in laws:
        for sc in scenarios:
            tr = run(law, sc)
            out.append(
                (
                    law,
                    sc.name,
                    tr.settle_time_s,
                    tr.final_error_m * 1e3,
                    tr.bound_switches,
                    tr.ripple_N() / 1e3,
                )
            )
    return out


# ---- the figures of docs/controller.md: python -m tests.controller.closed_loop -------------------


def perturbed_rigs(base: RigParams) -> dict[str, RigParams]:
    """The rig variants of the robustness table (the controller keeps the nominal datasheet)."""
    from dataclasses import replace

    b = base
    return {
        "nominal": b,
        "friction +30 %": replace(
            b, coulomb_force_N=1.3 * b.coulomb_force_N, stiction_force_N=1.3 * b.stiction_force_N
        ),
        "friction -30 %": replace(
            b, coulomb_force_N=0.7 * b.coulomb_force_N, stiction_force_N=0.7 * b.stiction_force_N
        ),
        "sigma2 x2": replace(b, sigma2_N_s_per_m=2 * b.sigma2_N_s_per_m),
        "sigma2 / 2": replace(b, sigma2_N_s_per_m=0.5 * b.sigma2_N_s_per_m),
        "sigma0 / 2": replace(b, sigma0_N_per_m=0.5 * b.sigma0_N_per_m),
        "v_s x2": replace(b, stribeck_velocity_m_per_s=2 * b.stribeck_velocity_m_per_s),
        "F_S = 2 F_C": replace(b, stiction_force_N=2 * b.coulomb_force_N),
        "80 ms valve": replace(b, thrust_valve_time_constant_s=0.08),
    }


def _fmt(tr: Trace) -> str:
    settle = "never" if tr.settle_time_s is None else f"{tr.settle_time_s:.2f} s"
    return (
        f"{settle:>8s} {tr.final_error_m * 1e3:8.4f} mm {tr.bound_switches:4d} sw "
        f"{tr.ripple_N() / 1e3:7.2f} kN"
    )


def report() -> None:  # pragma: no cover - prints the documentation's tables
    laws = ("lugre", "baseline", "pid", "lugre-tuned")
    print("nominal: settle, final (mean |e| last 5 s), bound switches, thrust ripple")
    for law in laws:
        for sc in (EXP1, EXP2, SIM1, SIM2, SIM3):
            print(f"  {law:12s} {sc.name}  {_fmt(run(law, sc))}")
    print("reading of eq. 16 (lugre, lab)")
    table = load_config("lab").law_table("lugre")
    table.pop("velocity")
    base = {k: v for k, v in table.items() if not k.startswith("lambda")}
    m = 970.0
    readings = {
        "lambda/m SI": (1000 / m, 1000 / m, 200 / m),
        "lambda/m N-mm": (1000 / m * 1e3, 1000 / m * 1e9, 200 / m),
        "lambda*m SI": (1000 * m, 1000 * m, 200 / m),
        "lambda*m N-mm": (1000 * m * 1e3, 1000 * m * 1e9, 200 / m),
    }
    for name, (g_f, g_j, g_z) in readings.items():
        gains = dict(
            base, gain_F_N_per_m=g_f, gain_J1_N_per_m3=g_j, gain_J2_N_s2_per_m3=g_j, gain_z=g_z
        )
        print(
            f"  {name:14s}", " | ".join(_fmt(run("lugre", sc, gains=gains)) for sc in (EXP1, EXP2))
        )
    import math

    no_boxes = dict(
        table, F_min_N=-math.inf, F_max_N=math.inf, J2_min_N_s_per_m=-math.inf, stability_margin=0.0
    )
    print(
        "  no boxes      ",
        " | ".join(_fmt(run("lugre", sc, gains=no_boxes)) for sc in (EXP1, EXP2)),
    )
    print("velocity estimators (exp1 | exp2)")
    for law in ("lugre", "lugre-tuned"):
        for vel in ("finite-difference", "kalman", "alpha-beta"):
            print(
                f"  {law:12s} {vel:18s}",
                " | ".join(_fmt(run(law, sc, velocity=vel)) for sc in (EXP1, EXP2)),
            )
    print("robustness (lab, exp1 and exp2 on each variant)")
    rigs = perturbed_rigs(load_rig("lab"))
    for law in laws:
        worst_settle, worst_final, switches, where = 0.0, 0.0, 0, ""
        for name, rp in rigs.items():
            for sc in (EXP1, EXP2):
                tr = run(law, sc, rig=rp)
                s = math.inf if tr.settle_time_s is None else tr.settle_time_s
                worst_settle = max(worst_settle, s)
                if tr.final_error_m > worst_final:
                    worst_final, where = tr.final_error_m, f"{name}, {sc.name}"
                switches += tr.bound_switches
        print(
            f"  {law:12s} worst settle {worst_settle:6.2f} s, worst final "
            f"{worst_final * 1e3:.4f} mm ({where}), {switches} switches"
        )


if __name__ == "__main__":  # pragma: no cover
    report()
