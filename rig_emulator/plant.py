"""The plant of the rig: m x'' = u - f - F with LuGre friction (paper eqs. 1-4), valves, end stops.

Pure: no I/O, no bus, no clock. ``advance`` integrates one interval with the method below.

Integrator: ``rig_emulator.integrator.step`` (exponential Rosenbrock exprb32, closed form for the
2x2 linear part, so the 40-50 us stiff mode of m/(sigma1+sigma2) is exact at any substep) with
adaptive substeps inside each interval; in steady sliding or sticking one substep covers the whole
80 ms. The valve pressures are first-order lags, integrated exactly (decaying exponentials). The
accuracy is checked against scipy Radau (rtol 1e-10) in tests/rig_emulator/test_integrator.py and
benchmarks/plant.py.

End stops and the SafeStop lock are one-sided hard stops: on contact x is clamped, v = 0, the bristle
is frozen; the plant leaves the stop when the net force (u - F - sigma0 z) pulls away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from protocol.errors import ConfigError
from rig_emulator.integrator import PlantConstants
from rig_emulator.integrator import step as _step
from rig_emulator.params import RigParams

#: Default local error target per substep (m, on x and z; on v via the slow time constant).
DEFAULT_TOLERANCE_M = 1e-10
_GAUSS_LO = 0.5 - 0.5 / math.sqrt(3.0)
_GAUSS_HI = 0.5 + 0.5 / math.sqrt(3.0)
_MIN_SUBSTEP_S = 1e-7
_MAX_SUBSTEPS = 20000


@dataclass(frozen=True)
class PlantState:
    """State of the plant at ``t_s`` (SI)."""

    t_s: float
    position_m: float
    velocity_m_per_s: float
    bristle_m: float  # LuGre z
    thrust_pressure_Pa: float  # actual pressure in the driven thrust cylinders (valve output)
    load_pressure_Pa: float  # actual load pressure (lab: load cylinders; machine: face pressure)
    group_mask: int = 1  # thrust groups driven during the last interval
    end_stop: int = 0  # -1 held at the retract side (stroke start or SafeStop lock), +1 extended, 0 free
    step_hint_s: float = 0.0  # integrator: substep that last met the tolerance (0 = none yet)


def initial_state(params: RigParams, position_m: float) -> PlantState:
    """The plant at rest at ``position_m``: no speed, relaxed bristles, zero pressures.

    :raises ConfigError: ``position_m`` outside the stroke.
    """
    if not params.stroke_min_m <= position_m <= params.stroke_max_m:
        raise ConfigError(
            f"position_m: {position_m!r} is outside the stroke "
            f"[{params.stroke_min_m:g}, {params.stroke_max_m:g}] m of rig {params.name!r}"
        )
    return PlantState(
        t_s=0.0,
        position_m=float(position_m),
        velocity_m_per_s=0.0,
        bristle_m=0.0,
        thrust_pressure_Pa=0.0,
        load_pressure_Pa=0.0,
        group_mask=params.all_groups_mask,
    )


# ---- forces ---------------------------------------------------------------------------------------


def g_function_m(params: RigParams, velocity_m_per_s: float) -> float:
    """g(v) of eq. (3): (F_C + (F_S - F_C) exp(-(v/v_s)^2)) / sigma0, in metres."""
    r = velocity_m_per_s / params.stribeck_velocity_m_per_s
    return (
        params.coulomb_force_N + (params.stiction_force_N - params.coulomb_force_N) * math.exp(-r * r)
    ) / params.sigma0_N_per_m


def bristle_rate_m_per_s(params: RigParams, state: PlantState) -> float:
    """dz/dt of eq. (2); zero while the plant is held at a stop."""
    if state.end_stop:
        return 0.0
    v = state.velocity_m_per_s
    return v - abs(v) / g_function_m(params, v) * state.bristle_m


def thrust_force_N(params: RigParams, state: PlantState) -> float:
    """u = thrust pressure x piston area x cylinders in the driven groups (bounded, Assumption 1)."""
    return state.thrust_pressure_Pa * params.piston_area_m2 * params.cylinders_in(state.group_mask)


def friction_force_N(params: RigParams, state: PlantState) -> float:
    """f = sigma0 z + sigma1 dz/dt + sigma2 v (eq. 2)."""
    return (
        params.sigma0_N_per_m * state.bristle_m
        + params.sigma1_N_s_per_m * bristle_rate_m_per_s(params, state)
        + params.sigma2_N_s_per_m * state.velocity_m_per_s
    )


def load_force_N(params: RigParams, state: PlantState) -> float:
    """F = load pressure x load area (earth pressure on the cutter head / load cylinders)."""
    return state.load_pressure_Pa * params.load_area_m2


# ---- advance --------------------------------------------------------------------------------------


def advance(
    params: RigParams,
    state: PlantState,
    *,
    thrust_pressure_setpoint_Pa: float,
    load_force_N: float,
    group_mask: int,
    dt_s: float,
    retract_lock_m: float | None = None,
    tolerance_m: float = DEFAULT_TOLERANCE_M,
) -> PlantState:
    """Integrate the plant over ``dt_s`` with constant valve set-points.

    :param thrust_pressure_setpoint_Pa: set-point of the thrust relief valve; clamped to
        [0, thrust_pressure_max_Pa] (Assumption 1). The actual pressure follows with the valve lag.
    :param load_force_N: demanded soil load F; the load valve set-point is F / load area, clamped to
        [0, load_pressure_max_Pa].
    :param group_mask: thrust groups driven (bit i = group i+1); undriven groups give no force.
    :param retract_lock_m: if given, the cylinders cannot retract below this position (SafeStop:
        pilot-operated check valves closed).
    :param tolerance_m: local error target per substep.
    """
    if not dt_s >= 0.0 or not math.isfinite(dt_s):
        raise ValueError(f"dt_s: expected a finite value >= 0, got {dt_s!r}")
    if dt_s == 0.0:
        return state
    p = params
    m = p.mass_kg
    p_set = min(max(float(thrust_pressure_setpoint_Pa), 0.0), p.thrust_pressure_max_Pa)
    pl_set = min(max(float(load_force_N) / p.load_area_m2, 0.0), p.load_pressure_max_Pa)
    ku = p.piston_area_m2 * p.cylinders_in(group_mask)  # u = ku * pressure
    kl = p.load_area_m2
    tau_t = p.thrust_valve_time_constant_s
    tau_l = p.load_valve_time_constant_s
    r1 = 1.0 / tau_t if tau_t > 0.0 else 0.0
    r2 = 1.0 / tau_l if tau_l > 0.0 else 0.0
    pt = state.thrust_pressure_Pa if tau_t > 0.0 else p_set
    pl = state.load_pressure_Pa if tau_l > 0.0 else pl_set
    lower = p.stroke_min_m if retract_lock_m is None else max(p.stroke_min_m, retract_lock_m)
    upper = p.stroke_max_m
    k = _constants(p)
    sigma0 = p.sigma0_N_per_m

    x, v, z = state.position_m, state.velocity_m_per_s, state.bristle_m
    stop = state.end_stop
    if stop == 0 and (x <= lower or x >= upper):  # lock engaged (or stroke edge) at the start
        if x <= lower and v <= 0.0:
            x, v, stop = lower, 0.0, -1
        elif x >= upper and v >= 0.0:
            x, v, stop = upper, 0.0, 1
    elif stop == -1 and x > lower:  # released lock / moved limit: free again
        stop = 0
    h = state.step_hint_s if state.step_hint_s > 0.0 else dt_s
    s = 0.0
    n = 0
    while s < dt_s:
        n += 1
        if n > _MAX_SUBSTEPS:
            raise RuntimeError(f"plant integrator: more than {_MAX_SUBSTEPS} substeps in {dt_s} s")
        rest = dt_s - s
        if stop:
            # held at a stop: only the pressures move; leave when the net force pulls away
            def press(ds: float) -> float:
                q1 = math.exp(-r1 * ds) if r1 else 1.0
                q2 = math.exp(-r2 * ds) if r2 else 1.0
                u = ku * (p_set + (pt - p_set) * q1)
                f_load = kl * (pl_set + (pl - pl_set) * q2)
                return stop * (u - f_load - sigma0 * z)  # > 0: pressing into the stop

            margin = -1e-9 * (ku * p.thrust_pressure_max_Pa + kl * p.load_pressure_max_Pa + 1.0)
            if press(0.0) > margin and press(rest) > margin:
                pt = p_set + (pt - p_set) * (math.exp(-r1 * rest) if r1 else 1.0)
                pl = pl_set + (pl - pl_set) * (math.exp(-r2 * rest) if r2 else 1.0)
                s = dt_s
                break
            if press(0.0) > margin:  # releases inside the rest of the interval: bisect
                lo_, hi_ = 0.0, rest
                for _ in range(40):
                    mid = 0.5 * (lo_ + hi_)
                    if press(mid) > margin:
                        lo_ = mid
                    else:
                        hi_ = mid
                pt = p_set + (pt - p_set) * (math.exp(-r1 * hi_) if r1 else 1.0)
                pl = pl_set + (pl - pl_set) * (math.exp(-r2 * hi_) if r2 else 1.0)
                s += hi_
            stop = 0
            continue
        # free motion: forcing b(s) = b0 + b1 e^{-r1 s} + b2 e^{-r2 s}
        b0 = (ku * p_set - kl * pl_set) / m
        b1 = ku * (pt - p_set) / m if r1 else 0.0
        b2 = -kl * (pl - pl_set) / m if r2 else 0.0
        h = min(h, rest)
        while True:
            x1, v1, z1, err = _step(k, x, v, z, h, b0, b1, r1, b2, r2)
            if err <= tolerance_m or h <= _MIN_SUBSTEP_S:
                break
            h *= max(0.1, 0.8 * (tolerance_m / err) ** (1.0 / 3.0))
        if x1 < lower or x1 > upper:  # an end stop inside the substep: find it, clamp, hold
            below = x1 < lower
            limit = lower if below else upper
            lo_, hi_ = 0.0, h
            for _ in range(50):
                mid = 0.5 * (lo_ + hi_)
                xm = _step(k, x, v, z, mid, b0, b1, r1, b2, r2)[0]
                if (xm < lower) if below else (xm > upper):
                    hi_ = mid
                else:
                    lo_ = mid
            z1 = _step(k, x, v, z, hi_, b0, b1, r1, b2, r2)[2]
            x1, v1 = limit, 0.0
            stop = -1 if below else 1
            h_used = hi_
        else:
            h_used = h
        q1 = math.exp(-r1 * h_used) if r1 else 1.0
        q2 = math.exp(-r2 * h_used) if r2 else 1.0
        pt = p_set + (pt - p_set) * q1
        pl = pl_set + (pl - pl_set) * q2
        x, v, z = x1, v1, z1
        s += h_used
        # next substep from the third-order error estimate of the second-order stage
        h = h_used * (5.0 if err <= 1e-4 * tolerance_m
                      else min(5.0, 0.9 * (tolerance_m / err) ** (1.0 / 3.0)))
    if r1 == 0.0:
        pt = p_set
    if r2 == 0.0:
        pl = pl_set
    return PlantState(
        t_s=state.t_s + dt_s,
        position_m=x,
        velocity_m_per_s=v,
        bristle_m=z,
        thrust_pressure_Pa=pt,
        load_pressure_Pa=pl,
        group_mask=int(group_mask),
        end_stop=stop,
        step_hint_s=min(h, dt_s) if h > 0 else 0.0,
    )


_CONSTANTS: dict[int, tuple[RigParams, PlantConstants]] = {}


def _constants(p: RigParams) -> PlantConstants:
    """The integrator's constants of ``p`` (cached per parameter object)."""
    hit = _CONSTANTS.get(id(p))
    if hit is not None and hit[0] is p:
        return hit[1]
    k = PlantConstants(p.mass_kg, p.sigma0_N_per_m, p.sigma1_N_s_per_m, p.sigma2_N_s_per_m,
                       p.coulomb_force_N, p.stiction_force_N, p.stribeck_velocity_m_per_s)
    if len(_CONSTANTS) > 64:
        _CONSTANTS.clear()
    _CONSTANTS[id(p)] = (p, k)
    return k


def with_time(state: PlantState, t_s: float) -> PlantState:
    """The same state re-stamped at ``t_s`` (for the node's clock bookkeeping)."""
    return replace(state, t_s=t_s)
