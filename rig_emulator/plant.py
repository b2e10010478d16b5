"""The plant of the rig: m x'' = u - f - F with LuGre friction (paper eqs. 1-4), valves, end stops.

Pure: no I/O, no bus, no clock. ``advance`` integrates one interval with the method below.

Integrator ("frozen-a exponential" with Picard correction of a). Write a(v) = |v|/g(v). Then

    z' = v - a z
    m v' = u - F - (sigma0 - sigma1 a) z - (sigma1 + sigma2) v,     x' = v

so the plant is *linear with constant coefficients* whenever a is held constant; the only nonlinearity
is a(v). The valve pressures are first-order lags, so u(t) - F(t) is a constant plus two decaying
exponentials over an interval. For a frozen a the 2x2 system (v, z) and the position are solved in
closed form (eigen-decomposition of the 2x2 matrix, expm1-based integrals, exponential particular
solutions): the stiff mode (m/(sigma1+sigma2), 40-50 us) is integrated exactly, whatever the substep.
The value of a for a substep is the mean of a(v(t)) over the substep (2-point Gauss), computed on the
trajectory of the previous guess (one Picard iteration); the change between guess and corrected
solution is the error estimate that sets the next substep. In steady sliding or sticking a is
constant and one substep covers the whole interval.

End stops and the SafeStop lock are one-sided hard stops: on contact x is clamped, v = 0, the bristle
is frozen; the plant leaves the stop when the net force (u - F - sigma0 z) pulls away.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, replace

from rig_emulator.params import RigParams

#: Default local error target per substep (m, on x and z; on v via the slow time constant).
DEFAULT_TOLERANCE_M = 2e-10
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

    :raises ValueError: ``position_m`` outside the stroke.
    """
    if not params.stroke_min_m <= position_m <= params.stroke_max_m:
        from protocol.errors import ConfigError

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


def thrust_pressure_bounds_Pa(params: RigParams) -> tuple[float, float]:
    """The set-point range the valve can realise (Assumption 1): [0, relief maximum]."""
    return 0.0, params.thrust_pressure_max_Pa


def derivatives(
    params: RigParams, position_m: float, velocity_m_per_s: float, bristle_m: float,
    thrust_force_N: float, load_force_N: float,
) -> tuple[float, float, float]:
    """(x', v', z') of eq. (4) for a free (not stopped) plant; used by tests and the reference."""
    v = velocity_m_per_s
    z = bristle_m
    dz = v - abs(v) / g_function_m(params, v) * z
    f = params.sigma0_N_per_m * z + params.sigma1_N_s_per_m * dz + params.sigma2_N_s_per_m * v
    return v, (thrust_force_N - f - load_force_N) / params.mass_kg, dz


# ---- the frozen-a closed-form solution ------------------------------------------------------------


class _Linear:
    """Closed-form solution over one substep of the plant with a frozen a.

    y = (v, z); y' = A y + e_v b(s), A = [[-c/m, -k/m], [1, -a]], k = sigma0 - sigma1 a,
    c = sigma1 + sigma2, b(s) = b0 + b1 exp(-r1 s) + b2 exp(-r2 s)  (valve lags).
    """

    __slots__ = ("complex_", "l1", "l2", "p1v", "p1z", "p2v", "p2z", "r1", "r2", "vs", "w1v", "w1z",
                 "w2v", "w2z", "x0", "zs")

    def __init__(self, a: float, cm: float, sigma0_m: float, sigma1_m: float, sigma2_m: float,
                 x0: float, v0: float, z0: float, b0: float, b1: float, r1: float, b2: float,
                 r2: float) -> None:
        km = sigma0_m - sigma1_m * a  # k/m
        det = sigma0_m + sigma2_m * a  # = c a / m + k / m  (> 0)
        zs = b0 / det
        vs = a * zs
        self.x0 = x0
        self.zs = zs
        self.vs = vs
        # exponential particular solutions w e^{-r s}: (A + r I) w = -e_v b
        w1v = w1z = w2v = w2z = 0.0
        if b1 != 0.0:
            d = (r1 - cm) * (r1 - a) + km
            if abs(d) < 1e-12 * (r1 * r1 + det):
                r1 *= 1.0 + 1e-7
                d = (r1 - cm) * (r1 - a) + km
            w1z = b1 / d
            w1v = -(r1 - a) * w1z
        if b2 != 0.0:
            d = (r2 - cm) * (r2 - a) + km
            if abs(d) < 1e-12 * (r2 * r2 + det):
                r2 *= 1.0 + 1e-7
                d = (r2 - cm) * (r2 - a) + km
            w2z = b2 / d
            w2v = -(r2 - a) * w2z
        self.r1, self.r2 = r1, r2
        self.w1v, self.w1z, self.w2v, self.w2z = w1v, w1z, w2v, w2z
        dv = v0 - vs - w1v - w2v
        dz = z0 - zs - w1z - w2z
        mu = -0.5 * (cm + a)
        q = mu * mu - det
        if abs(q) < 1e-14 * mu * mu:  # (near) double eigenvalue: split it a hair
            q = 1e-14 * mu * mu
        if q > 0.0:
            l1 = mu - math.sqrt(q)  # fast
            l2 = det / l1  # slow, without cancellation
            self.complex_ = False
        else:
            sq = cmath.sqrt(q)
            l1 = mu - sq
            l2 = mu + sq
            self.complex_ = True
        inv = 1.0 / (l1 - l2)
        # E(s) dy = e^{l1 s} P1 + e^{l2 s} P2 with P1 = (A - l2) dy / (l1 - l2), P2 = dy - P1
        p1v = ((-cm - l2) * dv - km * dz) * inv
        p1z = (dv - (a + l2) * dz) * inv
        self.l1, self.l2 = l1, l2
        self.p1v, self.p1z = p1v, p1z
        self.p2v, self.p2z = dv - p1v, dz - p1z

    def at(self, s: float) -> tuple[float, float, float]:
        """(x, v, z) at ``s`` seconds into the substep."""
        e1 = math.exp(-self.r1 * s) if self.w1v or self.w1z else 0.0
        e2 = math.exp(-self.r2 * s) if self.w2v or self.w2z else 0.0
        x = self.x0 + self.vs * s
        if e1:
            x -= self.w1v * math.expm1(-self.r1 * s) / self.r1
        if e2:
            x -= self.w2v * math.expm1(-self.r2 * s) / self.r2
        v = self.vs + self.w1v * e1 + self.w2v * e2
        z = self.zs + self.w1z * e1 + self.w2z * e2
        if self.complex_:
            q1 = cmath.exp(self.l1 * s)
            f1 = (q1 - 1.0) / self.l1
            x += 2.0 * (f1 * self.p1v).real
            v += 2.0 * (q1 * self.p1v).real
            z += 2.0 * (q1 * self.p1z).real
            return x, v, z
        l1 = self.l1
        l2 = self.l2
        q1 = math.exp(l1 * s)
        m2 = math.expm1(l2 * s)
        x += (q1 - 1.0) / l1 * self.p1v + m2 / l2 * self.p2v
        v += q1 * self.p1v + (m2 + 1.0) * self.p2v
        z += q1 * self.p1z + (m2 + 1.0) * self.p2z
        return x, v, z

    def v_at(self, s: float) -> float:
        """Velocity at ``s`` (cheaper than :meth:`at`)."""
        v = self.vs
        if self.w1v:
            v += self.w1v * math.exp(-self.r1 * s)
        if self.w2v:
            v += self.w2v * math.exp(-self.r2 * s)
        if self.complex_:
            return v + 2.0 * (cmath.exp(self.l1 * s) * self.p1v).real
        return v + math.exp(self.l1 * s) * self.p1v + math.exp(self.l2 * s) * self.p2v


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
    cm = (p.sigma1_N_s_per_m + p.sigma2_N_s_per_m) / m
    s0m = p.sigma0_N_per_m / m
    s1m = p.sigma1_N_s_per_m / m
    s2m = p.sigma2_N_s_per_m / m
    fc = p.coulomb_force_N
    dfs = p.stiction_force_N - p.coulomb_force_N
    inv_vs = 1.0 / p.stribeck_velocity_m_per_s
    sigma0 = p.sigma0_N_per_m

    def a_of(v: float) -> float:
        r = v * inv_vs
        return abs(v) * sigma0 / (fc + dfs * math.exp(-r * r))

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
    a_guess = a_of(v)
    s = 0.0
    n = 0
    while s < dt_s:
        n += 1
        if n > _MAX_SUBSTEPS:
            raise RuntimeError(f"plant integrator: more than {_MAX_SUBSTEPS} substeps in {dt_s} s")
        rest = dt_s - s
        e1 = math.exp(-r1 * rest) if r1 else 1.0
        e2 = math.exp(-r2 * rest) if r2 else 1.0
        if stop:
            # held at a stop: only the pressures move; leave when the net force pulls away
            def press(ds: float) -> float:
                q1 = math.exp(-r1 * ds) if r1 else 1.0
                q2 = math.exp(-r2 * ds) if r2 else 1.0
                u = ku * (p_set + (pt - p_set) * q1)
                f_load = kl * (pl_set + (pl - pl_set) * q2)
                return stop * (u - f_load - sigma0 * z)  # > 0: pressing into the stop

            if press(0.0) > 0.0 and press(rest) > 0.0:
                pt = p_set + (pt - p_set) * e1
                pl = pl_set + (pl - pl_set) * e2
                s = dt_s
                break
            if press(0.0) > 0.0:  # releases inside the rest of the interval: bisect
                lo_, hi_ = 0.0, rest
                for _ in range(40):
                    mid = 0.5 * (lo_ + hi_)
                    if press(mid) > 0.0:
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
            sol0 = _Linear(a_guess, cm, s0m, s1m, s2m, x, v, z, b0, b1, r1, b2, r2)
            a1 = 0.5 * (a_of(sol0.v_at(_GAUSS_LO * h)) + a_of(sol0.v_at(_GAUSS_HI * h)))
            sol1 = _Linear(a1, cm, s0m, s1m, s2m, x, v, z, b0, b1, r1, b2, r2)
            x0_, v0_, z0_ = sol0.at(h)
            x1_, v1_, z1_ = sol1.at(h)
            slow = abs(sol1.l2) if not sol1.complex_ else abs(sol1.l2.real)
            err = max(abs(x1_ - x0_), abs(z1_ - z0_), abs(v1_ - v0_) / slow)
            if err <= tolerance_m or h <= _MIN_SUBSTEP_S:
                break
            h *= max(0.1, 0.8 * math.sqrt(tolerance_m / err))
            a_guess = a1
        # crossing of an end stop inside the substep: find it, clamp, hold
        if x1_ < lower or x1_ > upper:
            limit = lower if x1_ < lower else upper
            lo_, hi_ = 0.0, h
            for _ in range(50):
                mid = 0.5 * (lo_ + hi_)
                xm = sol1.at(mid)[0]
                if (xm < lower) if limit == lower else (xm > upper):
                    hi_ = mid
                else:
                    lo_ = mid
            _, _, z1_ = sol1.at(hi_)
            x1_, v1_ = limit, 0.0
            stop = -1 if limit == lower else 1
            h_used = hi_
        else:
            h_used = h
        q1 = math.exp(-r1 * h_used) if r1 else 1.0
        q2 = math.exp(-r2 * h_used) if r2 else 1.0
        pt = p_set + (pt - p_set) * q1
        pl = pl_set + (pl - pl_set) * q2
        x, v, z = x1_, v1_, z1_
        s += h_used
        a_guess = a1
        # grow the next substep when the error was small (order ~2 in the a-variation)
        h = h_used * (4.0 if err <= 1e-3 * tolerance_m
                      else min(4.0, 0.9 * math.sqrt(tolerance_m / err)))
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


def with_time(state: PlantState, t_s: float) -> PlantState:
    """The same state re-stamped at ``t_s`` (for the node's clock bookkeeping)."""
    return replace(state, t_s=t_s)
