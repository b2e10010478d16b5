"""Lockstep closed loop of a controller configuration on the in-process plant (test helper).

Tests may import the emulator's plant (controller code may not): on each step k the encoder
position (rounded to 0.005 mm counts) goes into :class:`controller.loop.ControlLoop`, whose valve
set-point the plant then holds for one period. The paper's experiments (section 5) and
simulations (section 4) are given as :class:`Scenario`; metrics follow ``bench.metrics``
(settle = first time after which |e| < 0.5 mm for good; final = mean |e| over the last 5 s).
"""

from __future__ import annotations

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
SIM3 = Scenario("sim3", "machine", 0.0, 0.01, ((0.0, 1e-3),), 80.0,
                lambda st: 5e6 if st.position_m >= 0.04 else 4e6)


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
        return sum(1 for a, b in zip(at, at[1:], strict=False) if a != b)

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
        rows.append((t, state.position_m - out.reference.x_d_m, out.thrust_N,
                     out.measurement.velocity_m_per_s, d.load_estimate_N,
                     d.j2_estimate_N_s_per_m, d.bristle_estimate_m, d.adaptation_frozen))
        outs.append(out)
        load = scenario.load_N(state) if callable(scenario.load_N) else scenario.load_N
        state = rig_plant.advance(rp, state, thrust_pressure_setpoint_Pa=out.pressure_Pa,
                                  load_force_N=load, group_mask=cfg.group_mask, dt_s=period)
    a = np.array(rows, dtype=float)
    return Trace(a[:, 0], a[:, 1], a[:, 2], a[:, 3], [o.saturation for o in outs], a[:, 4],
                 a[:, 5], a[:, 6], a[:, 7].astype(bool), outs)


def summary(laws: Sequence[str], scenarios: Sequence[Scenario]) -> list[tuple]:
    """(law, scenario, settle s, final mm, bound switches, ripple kN) for each pair."""
    out = []
    for law in laws:
        for sc in scenarios:
            tr = run(law, sc)
            out.append((law, sc.name, tr.settle_time_s, tr.final_error_m * 1e3,
                        tr.bound_switches, tr.ripple_N() / 1e3))
    return out
