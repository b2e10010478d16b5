"""The compressible plant's substeps as a scalar kernel: its Jacobian is an arrowhead.

Pure numerics, no I/O. In (v, z, p_t, p_l) the Jacobian of ``compressible.derivative`` has a
full speed row and column and is diagonal elsewhere (bristle and chambers act on each other only
through the speed); the cracking pressures (c_t, c_l) are lags feeding one chamber each
("drivers"); the position is the integral of the speed, its effect on the chambers through C(x)
a forcing linear in time. The eigenvalues are the roots of ``F(lambda) = lambda - a - sum_j b_j
c_j / (lambda - d_j)`` (:mod:`rig_emulator.secular`); the eigenvectors are closed forms, ``w =
(1, c_j / (lambda - d_j))``, ``l = (1, b_j / (lambda - d_j))``, ``l . w = F'(lambda)``. The
substep is exprb32 as in ``compressible.step`` (same stage, correction and error estimate).

Written for the interpreter: plain floats (complex only for an oscillatory pair), the rates
inline, no object per substep, the whole loop of free substeps in :func:`run`, which hands a
substep back to the caller where the structure does not hold (steady bristle, clustered or
ill-conditioned eigenvalues) or an end stop is reached inside it.

Length: the one substep kernel reads best whole (~360 lines): its stages share locals bound once
for speed; the root finding is in :mod:`rig_emulator.secular`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from rig_emulator.integrator import phis
from rig_emulator.secular import FAR_POLE, anchored, polish3, roots

if TYPE_CHECKING:
    from rig_emulator.compressible import Interval

#: an eigenvalue or eigenvector entry: float, or complex for an oscillatory pair
Num = Any
_MAX_CONDITION = 1e8
_MIN_SEPARATION = 1e-7
_THIRD = 1.0 / 3.0
_INF = math.inf
_SIXTH = 1.0 / 6.0
_PHI4_SERIES = tuple(1.0 / math.factorial(j + 4) for j in range(10))  # 1/(j+4)!
#: phi-functions of the valve lags' h * mu: the same few substep lengths recur (whole steps)
_DRIVER_PHIS: dict[float, tuple[float, float, float, float]] = {}


def constants(k: Interval) -> tuple[Any, ...]:
    """The rig's and groups' constants in the order :func:`rates` and :func:`decompose` unpack
    them (the interval's two cracking targets follow, added by :func:`run`)."""
    return (
        k.m, k.s0, k.s1, k.s2, k.fc, k.dfs, k.inv_vs2, k.at, k.al, k.qt, k.ql, k.gt, k.gl,
        k.lt, k.ll, k.band * k.band, k.xmin, k.xmax, k.ct_slope, k.ct_base, k.cl_slope,
        k.cl_base, k.cylinder, k.rt, k.rl,
    )  # fmt: skip


def rates(c: tuple[Any, ...], y: tuple[float, ...]) -> tuple[float, ...]:
    """dy/dt of the free plant (``compressible.derivative`` without a stop or Jacobian)."""
    m, s0, s1, s2, fc, dfs, ivs2, at, al, qt, ql, gt, gl, lt, ll, band2, xmin, xmax = c[:18]
    x, v, z, pt, pl, ct, cl = y
    a0 = (v if v >= 0.0 else -v) * s0 / (fc + dfs * math.exp(-v * v * ivs2))
    fz = v - a0 * z
    fv = (at * pt - al * pl - s0 * z - s1 * fz - s2 * v) / m
    sx = x - xmin
    dp = pt - ct
    qr = 0.5 * gt * (dp + math.sqrt(dp * dp + band2))
    fpt = (qt - qr - at * v - lt * pt) / (c[18] * sx + c[19] if sx > 0.0 else c[19])
    if not c[22]:
        return v, fv, fz, fpt, 0.0, c[23] * (c[25] - ct), 0.0
    sx = xmax - x
    dp = pl - cl
    qr = 0.5 * gl * (dp + math.sqrt(dp * dp + band2))
    fpl = (ql - qr + al * v - ll * pl) / (c[20] * sx + c[21] if sx > 0.0 else c[21])
    return v, fv, fz, fpt, fpl, c[23] * (c[25] - ct), c[24] * (c[26] - cl)


def decompose(c: tuple[Any, ...], y: tuple[float, ...]) -> tuple[Any, ...] | None:
    """Rates, Jacobian entries and eigen-decomposition at ``y``; None where they do not hold."""
    (m, s0, s1, s2, fc, dfs, ivs2, at, al, qt, ql, gtc, glc, lt, ll, band2, xmin, xmax,
     cts, ctb, cls, clb, cyl, rt, rl, ctt, clt) = c  # fmt: skip
    x, v, z, pt, pl, ct, cl = y
    av = v if v >= 0.0 else -v
    e = math.exp(-v * v * ivs2)
    gs = fc + dfs * e
    a0 = av * s0 / gs
    fz = v - a0 * z
    force = at * pt - al * pl - s0 * z
    fv = (force - s1 * fz - s2 * v) / m
    sgn = (v > 0.0) - (v < 0.0)
    if sgn == 0:
        sgn = (force > 0.0) - (force < 0.0)
    cz = 1.0 - s0 * (sgn / gs + av * dfs * e * 2.0 * v * ivs2 / (gs * gs)) * z  # dz'/dv
    a = -(s1 * cz + s2) / m
    bz = -(s0 - s1 * a0) / m
    dz = -a0
    sx = x - xmin
    capt = cts * sx + ctb if sx > 0.0 else ctb
    dp = pt - ct
    root = math.sqrt(dp * dp + band2)
    fpt = (qt - 0.5 * gtc * (dp + root) - at * v - lt * pt) / capt
    dqr = 0.5 * gtc * (1.0 + dp / root)
    st = capt / at
    bt = at * at / (m * capt)  # scaled: the chamber's column is -1
    dt = -(dqr + lt) / capt
    ext = -fpt * cts / at if sx > 0.0 else 0.0
    gt = dqr / capt
    fct = rt * (ctt - ct)
    bcz = bz * cz
    if bcz == 0.0:
        return None  # a bristle at its steady deflection: not a spoke (general path)
    slow: list[Any]
    if cyl:
        sx = xmax - x
        capl = cls * sx + clb if sx > 0.0 else clb
        dp = pl - cl
        root = math.sqrt(dp * dp + band2)
        fpl = (ql - 0.5 * glc * (dp + root) + al * v - ll * pl) / capl
        dqr = 0.5 * glc * (1.0 + dp / root)
        sl = capl / al
        bl = -al * al / (m * capl)  # scaled: the chamber's column is +1
        dl = -(dqr + ll) / capl
        exl = fpl * cls / al if sx > 0.0 else 0.0
        gl = dqr / capl
        fcl = rl * (clt - cl)
        bc = (bcz, -bt, bl)
        d = (dz, dt, dl)
    else:  # direct load without a lag: the load pressure is a constant
        sl, bl, dl, exl, gl, fpl, fcl = 1e-12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        bc, d = (bcz, -bt, 0.0), (dz, dt, FAR_POLE)
    bcl, pole = (bl, dl) if cyl else (0.0, FAR_POLE)
    found_roots = roots(a, bc, d, cyl)
    if found_roots is None:
        return None
    lam_s, slow = found_roots
    found_all: list[tuple[Num, tuple[Num, Num, Num] | None]] = [(lam_s, None)]
    lams, sizes = [lam_s], [abs(lam_s)]
    # near a pole: |r - d_j| <= 1e-3 |d_j| (every d_j <= 0: the chambers' and bristle's decay)
    near_z, near_t, near_l = 1e-3 * (1e-9 - dz), 1e-3 * (1e-9 - dt), 1e-3 * (1e-9 + abs(pole))
    for r in slow:
        if abs(r - dz) <= near_z or abs(r - dt) <= near_t or abs(r - pole) <= near_l:
            found = anchored(a, bc, d, r)  # near a pole: keep c_j / (lambda - d_j)'s digits
        else:
            lam = polish3(a, bcz, -bt, bcl, dz, dt, pole, r)
            found = None if lam is None else (lam, None)
        if found is None:
            return None
        li = found[0]
        size = abs(li)
        for j in range(len(lams)):  # distinct: a polished guess may have found another's root
            if abs(li - lams[j]) <= _MIN_SEPARATION * (size + sizes[j] + 1e-3):
                return None
        found_all.append(found)
        lams.append(li)
        sizes.append(size)
    mut, mul = -rt, -rl
    # the drivers' right eigenvectors: core part of (J - mu) w = -g e_chamber
    wt = wl = None
    if mut != 0.0:
        sm = a - mut - bcz / (dz - mut) + bt / (dt - mut) - (bl / (dl - mut) if cyl else 0.0)
        wv = bt * gt / ((dt - mut) * sm)
        wt = (wv, -cz * wv / (dz - mut), (wv - gt) / (dt - mut), -wv / (dl - mut) if cyl else 0.0)
    if cyl and mul != 0.0:
        sm = a - mul - bcz / (dz - mul) + bt / (dt - mul) - bl / (dl - mul)
        wv = bl * gl / ((dl - mul) * sm)
        wl = (wv, -cz * wv / (dz - mul), wv / (dt - mul), (-gl - wv) / (dl - mul))
    eig = []
    for (li, diffs), size in zip(found_all, sizes, strict=True):
        if diffs is None:
            e0, e1 = li - dz, li - dt
            e2 = li - dl if cyl else 1.0
        else:
            e0, e1 = diffs[0], diffs[1]
            e2 = diffs[2] if cyl else 1.0
        rz, lz = cz / e0, bz / e0
        rtt, ltt = -1.0 / e1, bt / e1
        rll, lll = (1.0 / e2, bl / e2) if cyl else (0.0, 0.0)
        norm = 1.0 + rz * lz + rtt * ltt + rll * lll
        if type(li) is float:
            sr = 1.0 + rz * rz + rtt * rtt + rll * rll
            sn = 1.0 + lz * lz + ltt * ltt + lll * lll
        else:
            sr = 1.0 + abs(rz) ** 2 + abs(rtt) ** 2 + abs(rll) ** 2
            sn = 1.0 + abs(lz) ** 2 + abs(ltt) ** 2 + abs(lll) ** 2
        if norm == 0.0 or sr * sn > (_MAX_CONDITION * abs(norm)) ** 2:
            return None
        inv = 1.0 / norm  # l / (l . w): the projections need no division
        ldt = ldl = 0.0
        if wt is not None:  # apart from the valve lags' eigenvalues: their terms divide by it
            dm = li - mut
            if abs(dm) <= _MIN_SEPARATION * (size - mut):
                return None
            ldt = ltt * gt / dm * inv
        if wl is not None:
            dm = li - mul
            if abs(dm) <= _MIN_SEPARATION * (size - mul):
                return None
            ldl = lll * gl / dm * inv
        eig.append((li, rz, rtt, rll, inv, lz * inv, ltt * inv, lll * inv, ldt, ldl))
    f0 = (v, fv, fz, fpt, fpl, fct, fcl)
    return (f0, st, sl, a, bz, bt, bl, cz, dz, dt, dl, ext, exl, gt, gl, mut, mul, eig, wt, wl)


def stage(
    c: tuple[Any, ...], dec: tuple[Any, ...], y: tuple[float, ...], h: float
) -> tuple[tuple[float, ...], float]:
    """One exprb32 substep of length ``h`` from ``y``: the new state and its error (metres)."""
    (f0, st, sl, a, bz, bt, bl, cz, dz, dt, dl, ext, exl, gt, gl, mut, mul, eig, wt, wl) = dec
    x, v, z, pt, pl, ct, cl = y
    fv, fz = f0[1], f0[2]
    fst, fsl, fdt, fdl = f0[3] * st, f0[4] * sl, f0[5] * st, f0[6] * sl
    g1t, g1l = ext * v, exl * v  # the chambers' drift with the stroke, linear in time
    h2 = h * h
    # ---- stage: U - y0 = h phi1 f0 + h^2 phi2 g1; x picks up h^2 phi2 f0 + h^3 phi3 g1 --------
    dv: Num = 0.0
    dsz: Num = 0.0
    dst: Num = 0.0
    dsl: Num = 0.0
    dx: Num = h * v
    ph = []
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9 = _PHI4_SERIES
    for li, rz, rtt, rll, lv, lz, ltt, lll, ldt, ldl in eig:
        hl = h * li
        if type(hl) is not float:  # an oscillatory pair
            if hl.real > 40.0:
                return y, _INF
            p1, p2, p3, p4 = phis(hl)
        elif -0.25 < hl < 0.25:  # phi4's series to z^9 (1e-17), the others from it
            p4 = k0 + hl * (k1 + hl * (k2 + hl * (k3 + hl * (k4 + hl * (k5 + hl * (k6 + hl * (
                k7 + hl * (k8 + hl * k9))))))))  # fmt: skip
            p3 = _SIXTH + hl * p4
            p2 = 0.5 + hl * p3
            p1 = 1.0 + hl * p2
        elif hl > 40.0:
            return y, _INF
        else:  # phi_k(z) = (phi_{k-1}(z) - 1/(k-1)!) / z: 1e-12 at |z| = 0.25, where it is used
            p1 = (math.exp(hl) - 1.0) / hl
            p2 = (p1 - 1.0) / hl
            p3 = (p2 - 0.5) / hl
            p4 = (p3 - _SIXTH) / hl
        ph.append((p3, p4))
        af = lv * fv + lz * fz + ltt * fst + lll * fsl + ldt * fdt + ldl * fdl
        ag = ltt * g1t + lll * g1l
        coef = h * p1 * af + h2 * p2 * ag
        dv += coef
        dsz += coef * rz
        dst += coef * rtt
        dsl += coef * rll
        dx += h2 * (p2 * af + h * p3 * ag)
    ddt = ddl = 0.0
    if wt is not None:
        hm = h * mut
        pd = _DRIVER_PHIS.get(hm)
        if pd is None:
            if len(_DRIVER_PHIS) > 256:
                _DRIVER_PHIS.clear()
            pd = _DRIVER_PHIS[hm] = phis(hm)
        p1, p2, pt3, pt4 = pd
        ddt = h * p1 * fdt
        dv += ddt * wt[0]
        dsz += ddt * wt[1]
        dst += ddt * wt[2]
        dsl += ddt * wt[3]
        dx += h2 * p2 * fdt * wt[0]
    if wl is not None:
        hm = h * mul
        pd = _DRIVER_PHIS.get(hm)
        if pd is None:
            if len(_DRIVER_PHIS) > 256:
                _DRIVER_PHIS.clear()
            pd = _DRIVER_PHIS[hm] = phis(hm)
        p1, p2, pl3, pl4 = pd
        ddl = h * p1 * fdl
        dv += ddl * wl[0]
        dsz += ddl * wl[1]
        dst += ddl * wl[2]
        dsl += ddl * wl[3]
        dx += h2 * p2 * fdl * wl[0]
    dv, dsz, dst, dsl, dx = dv.real, dsz.real, dst.real, dsl.real, dx.real
    u = (x + dx, v + dv, z + dsz, pt + dst / st, pl + dsl / sl, ct + ddt / st, cl + ddl / sl)
    fu = rates(c, u)
    # ---- nonlinear remainder at the stage end: f(U) - f(y0) - J (U - y0), scaled --------------
    rv = fu[1] - fv - a * dv - bz * dsz - bt * dst - bl * dsl
    rsz = fu[2] - fz - cz * dv - dz * dsz
    rst = (fu[3] - f0[3]) * st + dv - dt * dst - ext * dx - gt * ddt
    rsl = (fu[4] - f0[4]) * sl - dv - dl * dsl - exl * dx - gl * ddl if c[22] else 0.0
    rdt = (fu[5] - f0[5]) * st - mut * ddt
    rdl = (fu[6] - f0[6]) * sl - mul * ddl
    # ---- correction 2 h phi3(hJ) D (x: 2 h^2 phi4), the error estimate ------------------------
    cv: Num = 0.0
    csz: Num = 0.0
    cst: Num = 0.0
    csl: Num = 0.0
    cx: Num = 0.0
    for (_li, rz, rtt, rll, lv, lz, ltt, lll, ldt, ldl), (p3, p4) in zip(eig, ph, strict=True):
        al_ = lv * rv + lz * rsz + ltt * rst + lll * rsl + ldt * rdt + ldl * rdl
        coef = 2.0 * h * p3 * al_
        cv += coef
        csz += coef * rz
        cst += coef * rtt
        csl += coef * rll
        cx += 2.0 * h2 * p4 * al_
    cdt = cdl = 0.0
    if wt is not None:
        cdt = 2.0 * h * pt3 * rdt
        cv += cdt * wt[0]
        csz += cdt * wt[1]
        cst += cdt * wt[2]
        csl += cdt * wt[3]
        cx += 2.0 * h2 * pt4 * rdt * wt[0]
    if wl is not None:
        cdl = 2.0 * h * pl3 * rdl
        cv += cdl * wl[0]
        csz += cdl * wl[1]
        cst += cdl * wl[2]
        csl += cdl * wl[3]
        cx += 2.0 * h2 * pl4 * rdl * wl[0]
    cv, csz, cst, csl, cx = cv.real, csz.real, cst.real, csl.real, cx.real
    err = max(abs(cx), 0.1 * abs(cv), abs(csz), abs(cst), abs(csl), abs(cdt), abs(cdl))
    if not err < _INF:
        return y, _INF
    out = (u[0] + cx, u[1] + cv, u[2] + csz, u[3] + cst / st, u[4] + csl / sl)
    return (*out, u[5] + cdt / st, u[6] + cdl / sl), err


def run(
    k: Interval,
    y: list[float],
    s: float,
    dt_s: float,
    hs: float,
    tolerance_m: float,
    bounds_m: tuple[float, float],
    min_substep_s: float,
) -> tuple[list[float], float, float, int]:
    """Free substeps from ``s`` toward ``dt_s`` as ``compressible.advance`` takes them.

    Returns (state, time reached, next substep, substeps taken). It stops early, before the
    substep concerned, where the decomposition does not hold or the stroke's end is crossed.
    """
    c = (*k.kernel, k.ct_target, k.cl_target)
    lower, upper = bounds_m
    yt = tuple(y)
    n = 0
    while s < dt_s:
        dec = decompose(c, yt)
        if dec is None:
            break
        rest = dt_s - s
        if hs > 0.8 * rest:
            hs = rest  # no sliver of a substep at the end
        while True:
            y1, err = stage(c, dec, yt, hs)
            if err <= tolerance_m or hs <= min_substep_s:
                break
            hs *= max(0.1, 0.8 * (tolerance_m / err) ** _THIRD) if err < _INF else 0.1
        if not lower <= y1[0] <= upper:
            break  # an end stop inside the substep: the caller finds it
        yt = y1
        s += hs
        n += 1
        hs *= 5.0 if err <= 1e-4 * tolerance_m else min(5.0, 0.9 * (tolerance_m / err) ** _THIRD)
    return list(yt), s, hs, n
