"""The compressible plant: chamber pressures as states of the oil (``[hydraulics] model``).

Pure numerics, no I/O. State ``y = (x, v, z, p_t, p_l, c_t, c_l)``: position, speed, LuGre
bristle, thrust and load chamber pressures, and the cracking pressures of the thrust and load
relief valves (spool lag). The equations are the plant's (paper eqs. 1-4) with ``u = A_t p_t`` and
``F = A_l p_l``, and the chamber laws of :mod:`rig_emulator.hydraulics`.

Integrator: exponential Rosenbrock exprb32 (as ``rig_emulator.numerics.ideal_substep``, Hochbruck &
Ostermann, Acta Numerica 2010, section 2.4) on the whole 7-state system: the Jacobian at the start
of each substep is diagonalised (pressures scaled to position-equivalents C p / A so the matrix is
balanced), the phi-functions are applied on its eigenvalues, the third-order correction is the
error estimate. Free substeps run in the scalar arrowhead kernel
(``rig_emulator.numerics.compressible_substep``, compiled by numba:
``rig_emulator.numerics.compiled_kernel``); what it hands back (end stops, the SafeStop lock, a
structure it does not cover) takes the general numpy decomposition of :func:`step`. Stiff modes (the
20-50 us mass-damper mode, the oil column, the relief valve) are exact at any substep length. End
stops and the SafeStop lock are hard stops as in the ideal plant.

Length: the plant's derivative, its Jacobian and the general step belong together (~380 lines).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from rig_emulator import hydraulics as hy
from rig_emulator.numerics import compiled_kernel as jit
from rig_emulator.numerics import compressible_substep as arrowhead
from rig_emulator.numerics.ideal_substep import phis
from rig_emulator.plant import PlantState

if TYPE_CHECKING:
    from rig_emulator.params import RigParams

_N = 7
#: Local error target per substep (m, position-equivalents): 10 nm keeps a 60 s lab run within
#: 0.1 um of Radau, 10x inside the 1 um claim (1 nm: 4 nm, at 1.4x the substeps; 30 nm: 0.7 um).
DEFAULT_TOLERANCE_M = 1e-8
_MIN_SUBSTEP_S = 1e-7
_MAX_SUBSTEPS = 20000
#: the rig- and mask-dependent part of Interval, per rig object and group mask
_BASES: dict[tuple[int, int], tuple[RigParams, dict[str, Any]]] = {}


class Interval:
    """Everything constant over one call of :func:`rig_emulator.plant.advance` (SI)."""

    def __init__(
        self,
        p: RigParams,
        group_mask: int,
        thrust_setting_Pa: float,
        load_setting_Pa: float,
        load_setpoint_Pa: float,
    ) -> None:
        hit = _BASES.get((id(p), group_mask))
        if hit is not None and hit[0] is p:
            self.__dict__.update(hit[1])
        else:
            self._base(p, group_mask)
            if len(_BASES) > 64:
                _BASES.clear()
            _BASES[(id(p), group_mask)] = (p, dict(self.__dict__))
        crack, band = hy.calibrated_cracking_Pa, self.band
        self.ct_target = (
            crack(thrust_setting_Pa, self.qt, self.lt, self.gt, band) if self.n else 0.0
        )
        # a direct load lags toward the set-point, as in the ideal plant
        cyl = self.cylinder
        self.cl_target = (
            crack(load_setting_Pa, self.ql, self.ll, self.gl, band) if cyl else load_setpoint_Pa
        )
        #: the kernel's constants (``arrowhead.run``'s ``c``)
        self.consts = (*self.kernel, float(self.ct_target), float(self.cl_target))
        self.stop = 0
        #: the last substep start and its decomposition (key, f0, J, scales, eig, vectors, inverse)
        self.cache: tuple[Any, ...] | None = None

    def _base(self, p: RigParams, group_mask: int) -> None:
        """What depends on the rig and the driven groups only (cached per rig object and mask)."""
        h = p.hydraulics
        self.m = p.mass_kg
        self.s0, self.s1, self.s2 = p.sigma0_N_per_m, p.sigma1_N_s_per_m, p.sigma2_N_s_per_m
        self.fc = p.coulomb_force_N
        self.dfs = p.stiction_force_N - p.coulomb_force_N
        self.inv_vs2 = 1.0 / p.stribeck_velocity_m_per_s**2
        groups = sum(1 for i in range(len(p.cylinder_groups)) if group_mask >> i & 1)
        self.n = p.cylinders_in(group_mask)
        self.at = p.piston_area_m2 * self.n
        self.al = p.load_area_m2
        self.qt, self.ql = hy.supply_flows_m3_per_s(h, groups)
        self.gt = h.thrust_relief_conductance_m3_per_s_per_Pa * groups
        self.gl = h.load_relief_conductance_m3_per_s_per_Pa
        self.lt = h.leakage_m3_per_s_per_Pa * self.n
        self.ll = h.leakage_m3_per_s_per_Pa
        self.band = h.relief_cracking_band_Pa
        self.xmin, self.xmax = p.stroke_min_m, p.stroke_max_m
        # C(x) = slope * stroke + base
        self.ct_slope = self.at / h.oil_bulk_modulus_Pa
        self.ct_base = hy.thrust_capacitance_m3_per_Pa(h, p.piston_area_m2, self.n, 0.0)
        self.cl_slope = self.al / h.oil_bulk_modulus_Pa
        self.cl_base = hy.load_capacitance_m3_per_Pa(h, self.al, 0.0)
        self.cylinder = h.load_cylinder
        tau_t, tau_l = p.thrust_valve_time_constant_s, p.load_valve_time_constant_s
        self.rt = 1.0 / tau_t if tau_t > 0.0 else 0.0
        self.rl = 1.0 / tau_l if tau_l > 0.0 else 0.0
        self.kernel = arrowhead.constants(self)

    def capacitances(self, x: float) -> tuple[float, float]:
        return (
            self.ct_slope * max(x - self.xmin, 0.0) + self.ct_base,
            self.cl_slope * max(self.xmax - x, 0.0) + self.cl_base,
        )


def derivative(
    k: Interval, y: list[float], jacobian: bool = False
) -> tuple[list[float], list[list[float]] | None]:
    """dy/dt, and (``jacobian``) the Jacobian as a list of rows."""
    x, v, z, pt, pl, ct, cl = y
    jac = [[0.0] * _N for _ in range(_N)] if jacobian else None
    if k.stop:
        dx = dv = dz = 0.0
        v = 0.0
    else:
        e = math.exp(-v * v * k.inv_vs2)
        gs = k.fc + k.dfs * e
        a = abs(v) * k.s0 / gs
        dz = v - a * z
        dv = (k.at * pt - k.al * pl - k.s0 * z - k.s1 * dz - k.s2 * v) / k.m
        dx = v
        if jac is not None:
            sgn = (v > 0.0) - (v < 0.0)
            if sgn == 0:
                acc = k.at * pt - k.al * pl - k.s0 * z
                sgn = (acc > 0.0) - (acc < 0.0)
            da = k.s0 * (sgn / gs + abs(v) * k.dfs * e * 2.0 * v * k.inv_vs2 / (gs * gs))
            dzdv, dzdz = 1.0 - da * z, -a
            jac[0][1] = 1.0
            jac[1][1] = -(k.s1 * dzdv + k.s2) / k.m
            jac[1][2] = -(k.s0 + k.s1 * dzdz) / k.m
            jac[1][3] = k.at / k.m
            jac[1][4] = -k.al / k.m
            jac[2][1], jac[2][2] = dzdv, dzdz
    cap_t, cap_l = k.capacitances(x)
    if k.n:
        qr, dqr = hy.relief_flow(k.gt, k.band, pt - ct)
        net = k.qt - qr - k.at * v - k.lt * pt
        dpt = net / cap_t
        if jac is not None:
            if x > k.xmin:
                jac[3][0] = -dpt * k.ct_slope / cap_t
            jac[3][1] = 0.0 if k.stop else -k.at / cap_t
            jac[3][3] = -(dqr + k.lt) / cap_t
            jac[3][5] = dqr / cap_t
    else:
        dpt = 0.0
    if k.cylinder:
        qr, dqr = hy.relief_flow(k.gl, k.band, pl - cl)
        dpl = (k.ql - qr + k.al * v - k.ll * pl) / cap_l
        if jac is not None:
            if x < k.xmax:
                jac[4][0] = dpl * k.cl_slope / cap_l
            jac[4][1] = 0.0 if k.stop else k.al / cap_l
            jac[4][4] = -(dqr + k.ll) / cap_l
            jac[4][6] = dqr / cap_l
        dcl = k.rl * (k.cl_target - cl)
        if jac is not None:
            jac[6][6] = -k.rl
    else:  # direct load: p_l lags the set-point (held in c_l) as in the ideal plant
        dpl = k.rl * (cl - pl)
        dcl = 0.0
        if jac is not None:
            jac[4][4] = -k.rl
            jac[4][6] = k.rl
    dct = k.rt * (k.ct_target - ct)
    if jac is not None:
        jac[5][5] = -k.rt
    return [dx, dv, dz, dpt, dpl, dct, dcl], jac


#: False: every substep through the general 7x7 eigen-decomposition (the reference path,
#: ``benchmarks/plant.py`` measures both); True: the arrowhead kernel where it holds.
USE_ARROWHEAD = True
#: True: the arrowhead kernel compiled by numba (``rig_emulator.numerics.compiled_kernel``); False:
#: the same source in the interpreter (``arrowhead.run``, the compiled kernel's ``py_func``).
USE_COMPILED = True


def warm_up() -> float:
    """Compile the kernel or load it from the cache now (a rig at start-up, before it announces
    itself ready), so the first step does not pay it; returns the seconds it took."""
    return jit.warm_up() if USE_ARROWHEAD and USE_COMPILED else 0.0


def step(k: Interval, y: list[float], h: float, scale: list[float]) -> tuple[list[float], float]:
    """One exprb32 substep of length ``h`` (general decomposition): new state, error (metres)."""
    key = (*y, k.stop, *scale)
    if k.cache is not None and k.cache[0] == key:  # a retried or bisected substep from the same y
        _, f0, js, sc, lam, vecs, vinv = k.cache
    else:
        f0, jac = derivative(k, y, jacobian=True)
        assert jac is not None
        # balance: pressures in position-equivalents (scale[i] m per Pa), unit scale elsewhere
        sc = np.asarray(scale)
        js = np.array(jac) * sc[:, None] / sc[None, :]
        lam, vecs = np.linalg.eig(js)
        try:
            vinv = np.linalg.inv(vecs)
        except np.linalg.LinAlgError:
            return y, math.inf
        k.cache = (key, f0, js, sc, lam, vecs, vinv)
    hl = h * lam
    if np.max(hl.real) > 40.0:
        return y, math.inf
    ph = [phis(z) for z in hl.tolist()]
    p1, p3 = np.array([q[0] for q in ph]), np.array([q[2] for q in ph])
    fs = np.array(f0) * sc
    du = (vecs @ (p1 * (vinv @ fs))).real * h
    dul = du.tolist()
    u = [y[i] + dul[i] / scale[i] for i in range(_N)]
    fu, _ = derivative(k, u)
    # nonlinear remainder at the stage end: f(U) - f(y0) - J (U - y0), scaled
    d = (np.array(fu) - f0) * sc - js @ du
    corr = ((vecs @ (p3 * (vinv @ d))).real * (2.0 * h)).tolist()
    err = 0.0
    for i in range(_N):
        e = abs(corr[i]) * (0.1 if i == 1 else 1.0)  # velocity: x 0.1 s
        if e > err:
            err = e
    if not math.isfinite(err):
        return y, math.inf
    return [u[i] + corr[i] / scale[i] for i in range(_N)], err


def scales(k: Interval, x: float) -> list[float]:
    """Position-equivalents of the pressure states (m per Pa): C(x) / A."""
    cap_t, cap_l = k.capacitances(x)
    st = cap_t / k.at if k.n else 1e-12
    sl = cap_l / k.al if k.cylinder else 1e-12
    return [1.0, 1.0, 1.0, st, sl, st, sl]


def advance(
    p: RigParams,
    state: PlantState,
    *,
    thrust_setpoint_Pa: float,
    load_setpoint_Pa: float,
    group_mask: int,
    dt_s: float,
    lower_m: float,
    upper_m: float,
    tolerance_m: float,
) -> PlantState:
    """``rig_emulator.plant.advance`` for the compressible model (set-points already clamped)."""
    h = p.hydraulics
    vs = state.valves
    old_t = vs.thrust_setting_Pa if vs is not None else thrust_setpoint_Pa
    old_l = vs.load_setting_Pa if vs is not None else load_setpoint_Pa
    set_t = hy.play_Pa(old_t, thrust_setpoint_Pa, h.thrust_relief_hysteresis_Pa)
    set_l = hy.play_Pa(old_l, load_setpoint_Pa, h.load_relief_hysteresis_Pa)
    k = Interval(
        p,
        group_mask,
        max(set_t, h.thrust_relief_min_pressure_Pa),
        max(set_l, h.load_relief_min_pressure_Pa),
        load_setpoint_Pa,
    )
    pt, pl = state.thrust_pressure_Pa, state.load_pressure_Pa
    n_old = p.cylinders_in(state.group_mask)
    if k.n > n_old:  # groups joining with drained chambers: the oil spreads over them
        pt *= (n_old / k.n) if n_old else 0.0
    ct = vs.thrust_cracking_Pa if vs is not None and k.rt else k.ct_target
    cl = vs.load_cracking_Pa if vs is not None and k.rl else k.cl_target
    if not k.cylinder:
        cl = load_setpoint_Pa
        if not k.rl:
            pl = load_setpoint_Pa
    y = [state.position_m, state.velocity_m_per_s, state.bristle_m, pt, pl, ct, cl]
    y = [float(q) for q in y]  # the compiled kernel takes floats
    stop = state.end_stop
    x = y[0]
    if stop == 0 and (x <= lower_m or x >= upper_m):
        if x <= lower_m and y[1] <= 0.0:
            y[0], y[1], stop = lower_m, 0.0, -1
        elif x >= upper_m and y[1] >= 0.0:
            y[0], y[1], stop = upper_m, 0.0, 1
    elif stop == -1 and x > lower_m:
        stop = 0
    margin = -1e-9 * (k.at * p.thrust_pressure_max_Pa + k.al * p.load_pressure_max_Pa + 1.0)

    def press(yy: list[float]) -> float:  # > 0: pressing into the stop
        return float(stop * (k.at * yy[3] - k.al * yy[4] - k.s0 * yy[2]))

    hs = state.step_hint_s if state.step_hint_s > 0.0 else dt_s
    s = 0.0
    n = 0
    err = 0.0
    fast = USE_ARROWHEAD and k.n and (k.cylinder or not k.rl)
    kernel = (jit.kernel() if USE_COMPILED else arrowhead.run) if fast else None
    while s < dt_s:
        if kernel is not None and not stop:
            k.stop = 0
            yt, s, hs, taken = kernel(
                k.consts,
                (y[0], y[1], y[2], y[3], y[4], y[5], y[6]),
                s,
                dt_s,
                hs,
                tolerance_m,
                lower_m,
                upper_m,
                _MIN_SUBSTEP_S,
            )
            y = list(yt)
            n += taken
            if s >= dt_s:
                break
        n += 1
        if n > _MAX_SUBSTEPS:
            raise RuntimeError(f"plant integrator: more than {_MAX_SUBSTEPS} substeps in {dt_s} s")
        if stop and press(y) <= margin:
            stop = 0  # the net force pulls away from the stop
        k.stop = stop
        sc = scales(k, y[0])
        rest = dt_s - s
        hs = rest if hs > 0.8 * rest else hs  # no sliver of a substep at the end
        while True:
            y1, err = step(k, y, hs, sc)
            if err <= tolerance_m or hs <= _MIN_SUBSTEP_S:
                break
            hs *= max(0.1, 0.8 * (tolerance_m / err) ** (1.0 / 3.0)) if math.isfinite(err) else 0.1
        used = hs
        if stop and press(y1) <= margin:  # released inside the substep: bisect the release
            lo, hi = 0.0, hs
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if press(step(k, y, mid, sc)[0]) > margin:
                    lo = mid
                else:
                    hi = mid
            used = max(hi, _MIN_SUBSTEP_S)
            y1 = step(k, y, used, sc)[0]
            stop = 0
        elif not stop and (y1[0] < lower_m or y1[0] > upper_m):  # an end stop: find it, hold
            below = y1[0] < lower_m
            lo, hi = 0.0, hs
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                xm = step(k, y, mid, sc)[0][0]
                if (xm < lower_m) if below else (xm > upper_m):
                    hi = mid
                else:
                    lo = mid
            used = hi
            y1 = step(k, y, used, sc)[0]
            y1[0], y1[1] = (lower_m if below else upper_m), 0.0
            stop = -1 if below else 1
        if stop:
            y1[1] = 0.0
        y = y1
        s += used
        hs = used * (
            5.0 if err <= 1e-4 * tolerance_m else min(5.0, 0.9 * (tolerance_m / err) ** (1.0 / 3.0))
        )
    return PlantState(
        t_s=state.t_s + dt_s,
        position_m=y[0],
        velocity_m_per_s=y[1],
        bristle_m=y[2],
        thrust_pressure_Pa=y[3],
        load_pressure_Pa=y[4],
        group_mask=int(group_mask),
        end_stop=stop,
        step_hint_s=min(hs, dt_s) if hs > 0 else 0.0,
        valves=hy.ValveState(y[5], y[6], set_t, set_l),
    )
