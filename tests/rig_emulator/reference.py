"""Reference solution of the plant with scipy's Radau, and the accuracy/benchmark scenarios.

Test and benchmark support, not part of the product (scipy is needed here only): used by
``benchmarks/plant.py`` and ``benchmarks/plant_golden.py`` (which writes the golden files the tests
compare against). The reference integrates the same equations interval by interval with
``solve_ivp(method="Radau")`` and an analytic Jacobian: eq. 4 plus the first-order valve lags for
the ideal plant, ``rig_emulator.compressible.derivative`` for the compressible one. It has no end
stops, so scenarios must stay inside the stroke.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig_emulator.params import RigParams
from rig_emulator.plant import PlantState, advance, initial_state


@dataclass(frozen=True)
class Command:
    """Constant valve set-points over one interval."""

    thrust_pressure_setpoint_Pa: float
    load_force_N: float
    group_mask: int


def scenario_lab_60s(params: RigParams, period_s: float = 0.08) -> list[Command]:
    """60 s of the lab rig, open loop, exercising every regime of the friction.

    Start from rest below break-away (pre-sliding only), break-away and sliding near 1 mm/s with
    a per-step command ripple like a controller's, a slow stick-slip section (thrust oscillating
    around break-away), a load step of +100 kN at 30 s, a reversal (load above thrust: pushed
    back) and a final stop. Deterministic (fixed seed).
    """
    rng = np.random.default_rng(20240607)
    area = params.piston_area_m2 * params.cylinders_in(1)
    n = round(60.0 / period_s)
    out = []
    for k in range(n):
        t = k * period_s
        load = 300e3 if t < 30.0 else 400e3
        friction_break = params.stiction_force_N
        if t < 3.0:  # below break-away: pre-sliding only
            force = load + 0.8 * friction_break * t / 3.0
        elif t < 18.0:  # sliding around 1 mm/s, controller-like ripple
            force = load + params.steady_friction_N(1e-3) + 2e3 * rng.standard_normal()
        elif t < 30.0:  # stick-slip: thrust oscillating around the break-away force
            force = load + friction_break * (1.0 + 0.15 * math.sin(2 * math.pi * 0.4 * t))
            force += 1e3 * rng.standard_normal()
        elif t < 40.0:  # after the load step: slow advance at ~0.33 mm/s
            force = load + params.steady_friction_N(0.33e-3) + 2e3 * rng.standard_normal()
        elif t < 48.0:  # reversed: load above thrust, pushed back
            force = load - params.steady_friction_N(0.5e-3)
        elif t < 56.0:  # forward again at 0.5 mm/s
            force = load + params.steady_friction_N(0.5e-3) + 2e3 * rng.standard_normal()
        else:  # hold below break-away
            force = load
        out.append(Command(force / area, load, 1))
    return out


def run_plant(
    params: RigParams,
    commands: Sequence[Command],
    period_s: float,
    x0_m: float,
    tolerance_m: float | None = None,
) -> np.ndarray:
    """States at every step boundary with :func:`advance`: rows (t, x, v, z, p_thrust, p_load)."""
    state = initial_state(params, x0_m)
    rows = [_row(state)]
    kwargs = {} if tolerance_m is None else {"tolerance_m": tolerance_m}
    for c in commands:
        state = advance(
            params,
            state,
            thrust_pressure_setpoint_Pa=c.thrust_pressure_setpoint_Pa,
            load_force_N=c.load_force_N,
            group_mask=c.group_mask,
            dt_s=period_s,
            **kwargs,
        )
        rows.append(_row(state))
    return np.array(rows)


def _row(s: PlantState) -> tuple[float, ...]:
    return (
        s.t_s,
        s.position_m,
        s.velocity_m_per_s,
        s.bristle_m,
        s.thrust_pressure_Pa,
        s.load_pressure_Pa,
    )


def run_radau(
    params: RigParams,
    commands: Sequence[Command],
    period_s: float,
    x0_m: float,
    rtol: float = 1e-10,
) -> np.ndarray:
    """The same run with ``solve_ivp(method="Radau", rtol)`` per interval (tiny atol)."""
    from scipy.integrate import solve_ivp

    if params.hydraulics.compressible:
        return run_radau_compressible(params, commands, period_s, x0_m, rtol)

    p = params
    m = p.mass_kg
    s0, s1, s2 = p.sigma0_N_per_m, p.sigma1_N_s_per_m, p.sigma2_N_s_per_m
    fc, dfs, vs = (
        p.coulomb_force_N,
        p.stiction_force_N - p.coulomb_force_N,
        p.stribeck_velocity_m_per_s,
    )
    tau_t, tau_l = p.thrust_valve_time_constant_s, p.load_valve_time_constant_s
    y = np.array([x0_m, 0.0, 0.0, 0.0, 0.0])
    rows = [(0.0, *y)]
    atol = np.array([1e-13, 1e-13, 1e-14, 1e-4, 1e-4])

    for k, c in enumerate(commands):
        p_set = min(max(c.thrust_pressure_setpoint_Pa, 0.0), p.thrust_pressure_max_Pa)
        pl_set = min(max(c.load_force_N / p.load_area_m2, 0.0), p.load_pressure_max_Pa)
        ku = p.piston_area_m2 * p.cylinders_in(c.group_mask)
        kl = p.load_area_m2
        if tau_t == 0.0:
            y[3] = p_set
        if tau_l == 0.0:
            y[4] = pl_set

        def rhs(
            _t: float,
            yy: np.ndarray,
            p_set: float = p_set,
            pl_set: float = pl_set,
            ku: float = ku,
            kl: float = kl,
        ) -> np.ndarray:
            _x, v, z, pt, pl = (float(q) for q in yy)
            g = (fc + dfs * math.exp(-((v / vs) ** 2))) / s0
            dz = v - abs(v) / g * z
            f = s0 * z + s1 * dz + s2 * v
            return np.array(
                [
                    v,
                    (ku * pt - kl * pl - f) / m,
                    dz,
                    (p_set - pt) / tau_t if tau_t > 0.0 else 0.0,
                    (pl_set - pl) / tau_l if tau_l > 0.0 else 0.0,
                ]
            )

        def jac(_t: float, yy: np.ndarray, ku: float = ku, kl: float = kl) -> np.ndarray:
            _x, v, z, _pt, _pl = (float(q) for q in yy)
            e = math.exp(-((v / vs) ** 2))
            gs = fc + dfs * e  # sigma0 g
            a = abs(v) * s0 / gs
            sgn = (v > 0) - (v < 0)
            dgs = dfs * e * (-2.0 * v / (vs * vs))
            da = sgn * s0 / gs - abs(v) * s0 * dgs / (gs * gs)
            ddz_dv = 1.0 - da * z
            ddz_dz = -a
            jj = np.zeros((5, 5))
            jj[0, 1] = 1.0
            jj[1, 1] = -(s1 * ddz_dv + s2) / m
            jj[1, 2] = -(s0 + s1 * ddz_dz) / m
            jj[1, 3] = ku / m
            jj[1, 4] = -kl / m
            jj[2, 1] = ddz_dv
            jj[2, 2] = ddz_dz
            jj[3, 3] = -1.0 / tau_t if tau_t > 0.0 else 0.0
            jj[4, 4] = -1.0 / tau_l if tau_l > 0.0 else 0.0
            return jj

        t0 = k * period_s
        sol = solve_ivp(rhs, (t0, t0 + period_s), y, method="Radau", rtol=rtol, atol=atol, jac=jac)
        if not sol.success:
            raise RuntimeError(f"Radau failed at step {k}: {sol.message}")
        y = sol.y[:, -1].copy()
        rows.append((t0 + period_s, *y))
    return np.array(rows)


def run_radau_compressible(
    params: RigParams,
    commands: Sequence[Command],
    period_s: float,
    x0_m: float,
    rtol: float = 1e-10,
) -> np.ndarray:
    """:func:`run_radau` for ``model = "compressible"``: the 7-state system of
    ``rig_emulator.compressible`` (valve settings and hysteresis as the plant applies them)."""
    from scipy.integrate import solve_ivp

    from rig_emulator import compressible as cp
    from rig_emulator import hydraulics as hy

    p, hp = params, params.hydraulics
    y: list[float] | None = None
    set_t = set_l = 0.0
    rows = [(0.0, x0_m, 0.0, 0.0, 0.0, 0.0)]
    atol = np.array([1e-13, 1e-13, 1e-14, 1e-3, 1e-3, 1e-3, 1e-3])
    for k, c in enumerate(commands):
        p_set = min(max(c.thrust_pressure_setpoint_Pa, 0.0), p.thrust_pressure_max_Pa)
        pl_set = min(max(c.load_force_N / p.load_area_m2, 0.0), p.load_pressure_max_Pa)
        if y is None:
            set_t, set_l = p_set, pl_set
        set_t = hy.play_Pa(set_t, p_set, hp.thrust_relief_hysteresis_Pa)
        set_l = hy.play_Pa(set_l, pl_set, hp.load_relief_hysteresis_Pa)
        iv = cp.Interval(
            p,
            c.group_mask,
            max(set_t, hp.thrust_relief_min_pressure_Pa),
            max(set_l, hp.load_relief_min_pressure_Pa),
            pl_set,
        )
        if y is None:
            y = [x0_m, 0.0, 0.0, 0.0, 0.0, iv.ct_target, iv.cl_target]
        if not iv.rt:
            y[5] = iv.ct_target
        if not iv.cylinder:
            y[6] = pl_set
            if not iv.rl:
                y[4] = pl_set
        elif not iv.rl:
            y[6] = iv.cl_target

        def rhs(_t: float, yy: np.ndarray, iv: cp.Interval = iv) -> list[float]:
            return cp.derivative(iv, yy.tolist())[0]

        def jac(_t: float, yy: np.ndarray, iv: cp.Interval = iv) -> np.ndarray:
            return np.array(cp.derivative(iv, yy.tolist(), jacobian=True)[1])

        t0 = k * period_s
        sol = solve_ivp(rhs, (t0, t0 + period_s), y, method="Radau", rtol=rtol, atol=atol, jac=jac)
        if not sol.success:
            raise RuntimeError(f"Radau failed at step {k}: {sol.message}")
        y = sol.y[:, -1].tolist()
        rows.append((t0 + period_s, *y[:5]))
    return np.array(rows)


# ---- the cases of the golden files (benchmarks/plant_golden.py writes them) ---------------------

PERIOD_S = 0.08


def machine_commands(
    p: RigParams, duration_s: float, seed: int, ramp_s: float, step_at_s: float
) -> list[Command]:
    """The machine: break-away, ~1 mm/s with ripple, earth pressure 4 -> 5 MN at ``step_at_s``."""
    rng = np.random.default_rng(seed)
    area = p.piston_area_m2 * p.cylinder_count
    out = []
    for k in range(round(duration_s / PERIOD_S)):
        t = k * PERIOD_S
        load = 4e6 if t < step_at_s else 5e6
        force = load + (
            0.9 * p.stiction_force_N * t / ramp_s
            if t < ramp_s
            else p.steady_friction_N(1e-3) + 2e5 * rng.standard_normal()
        )
        out.append(Command(force / area, load, p.all_groups_mask))
    return out


def underdamped(p: RigParams) -> RigParams:
    """The lab rig with friction damping low enough for complex eigenvalues at rest."""
    import dataclasses

    return dataclasses.replace(
        p, sigma1_N_s_per_m=1e4, sigma2_N_s_per_m=2e6, thrust_valve_time_constant_s=0.0
    )


def underdamped_commands(p: RigParams) -> list[Command]:
    nets = [30e3] * 5 + [62e3] * 10 + [50e3] * 10 + [-50e3] * 10
    return [Command((300e3 + f) / p.piston_area_m2, 300e3, 1) for f in nets]


def radau_cases() -> dict[str, tuple[RigParams, list[Command], float]]:
    """name -> (rig, commands, start position) of the Radau golden file."""
    from rig_emulator.params import load_rig

    lab, machine = load_rig("lab"), load_rig("machine")
    lab_h, machine_h = load_rig("lab-hydraulic"), load_rig("machine-hydraulic")
    return {
        "lab_60s": (lab, scenario_lab_60s(lab, PERIOD_S), 0.1995),
        "machine_8s": (machine, machine_commands(machine, 8.0, 3, 1.5, 4.0), 0.1),
        "lab_underdamped": (underdamped(lab), underdamped_commands(lab), 0.2),
        "lab_hydraulic_60s": (lab_h, scenario_lab_60s(lab_h, PERIOD_S), 0.1995),
        "machine_hydraulic_20s": (machine_h, machine_commands(machine_h, 20.0, 5, 3.0, 12.0), 0.1),
    }


def radau_case_params(name: str) -> RigParams:
    """The rig of golden case ``name`` without building its commands."""
    from rig_emulator.params import load_rig

    if name == "lab_underdamped":
        return underdamped(load_rig("lab"))
    rig = name.rsplit("_", 1)[0].replace("_", "-")
    return load_rig(rig)


def commands_array(commands: Sequence[Command]) -> np.ndarray:
    return np.array(
        [(c.thrust_pressure_setpoint_Pa, c.load_force_N, c.group_mask) for c in commands],
        dtype=float,
    )


def commands_from_array(rows: np.ndarray) -> list[Command]:
    return [Command(float(a), float(b), int(m)) for a, b, m in rows.tolist()]
