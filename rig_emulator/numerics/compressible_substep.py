"""The compressible plant's substeps as a scalar kernel: its Jacobian is an arrowhead.

Pure numerics, no I/O. In (v, z, p_t, p_l) the Jacobian of ``compressible.derivative`` has a
full speed row and column and is diagonal elsewhere (bristle and chambers act on each other only
through the speed); the cracking pressures (c_t, c_l) are lags feeding one chamber each
("drivers"); the position is the integral of the speed, its effect on the chambers through C(x)
a forcing linear in time. The eigenvalues are the roots of ``F(lambda) = lambda - a - sum_j b_j
c_j / (lambda - d_j)`` (:mod:`rig_emulator.numerics.eigenvalues`); the eigenvectors are closed
forms, ``w = (1, c_j / (lambda - d_j))``, ``l = (1, b_j / (lambda - d_j))``, ``l . w = F'(lambda)``.
The substep is exprb32 as in ``compressible.step`` (same stage, correction and error estimate).

One source for numba and the interpreter: :mod:`rig_emulator.numerics.compiled_kernel` compiles
:func:`run` and everything it calls (``numba.njit``, IEEE arithmetic); ``run`` itself is the
interpreter's version. So the kernel is type-stable: floats and tuples of floats in and out, the
eigenvalues and eigenvector entries complex throughout (a real one has a zero imaginary part and the
same digits as in float arithmetic), no object, no cache, ``(ok, ...)`` where a step may fail.
:func:`run` takes the whole loop of free substeps and hands a substep back to the caller where the
structure does not hold (steady bristle, clustered or ill-conditioned eigenvalues) or an end stop is
reached inside it.

Length: the one substep kernel reads best whole (~410 lines): its stages share locals bound once
for speed; the root finding is in :mod:`rig_emulator.numerics.eigenvalues`.
"""

from __future__ import annotations

import cmath
import math
from typing import TYPE_CHECKING, Any

from rig_emulator.numerics.eigenvalues import FAR_POLE, anchored, polish3, roots

if TYPE_CHECKING:
    from rig_emulator.compressible import Interval

#: the kernel's constants (:func:`constants` and the two cracking targets): 27 floats
Consts = tuple[float, ...]
#: what :func:`decompose` returns, starting with its ok flag
Decomposition = tuple[Any, ...]
_MAX_CONDITION = 1e8
_MIN_SEPARATION = 1e-7
_THIRD = 1.0 / 3.0
_INF = math.inf
_SIXTH = 1.0 / 6.0
_PHI4_SERIES = tuple(1.0 / math.factorial(j + 4) for j in range(10))  # 1/(j+4)!
#: ``integrator.phis``'s series of phi4 (to z^13, used below |z| = 0.6)
_PHI4_SERIES14 = tuple(1.0 / math.factorial(j + 4) for j in range(14))
#: an eigenpair is (lambda, w_z, w_t, w_l, 1/(l.w), l_z, l_t, l_l (over l.w), driver terms t, l)
_NO_EIGEN = (0j, 0j, 0j, 0j, 0j, 0j, 0j, 0j, 0j, 0j)
_ZERO4 = (0.0, 0.0, 0.0, 0.0)


def constants(k: Interval) -> tuple[float, ...]:
    """The rig's and groups' constants in the order :func:`rates` and :func:`decompose` unpack
    them (the interval's two cracking targets follow, added by the caller); all floats."""
    return tuple(
        float(q)
        for q in (
            k.m, k.s0, k.s1, k.s2, k.fc, k.dfs, k.inv_vs2, k.at, k.al, k.qt, k.ql, k.gt, k.gl,
            k.lt, k.ll, k.band * k.band, k.xmin, k.xmax, k.ct_slope, k.ct_base, k.cl_slope,
            k.cl_base, k.cylinder, k.rt, k.rl,
        )
    )  # fmt: skip


def phis_real(z: float) -> tuple[float, float, float, float]:
    """(phi1, phi2, phi3, phi4)(z) for a real ``z``: ``integrator.phis``, operation for
    operation."""
    if abs(z) < 0.6:
        p4 = _PHI4_SERIES14[13]
        for j in range(12, -1, -1):
            p4 = p4 * z + _PHI4_SERIES14[j]
        p3 = _SIXTH + z * p4
        p2 = 0.5 + z * p3
        p1 = 1.0 + z * p2
        return p1, p2, p3, p4
    e = math.exp(z)
    p1 = (e - 1.0) / z
    p2 = (p1 - 1.0) / z
    p3 = (p2 - 0.5) / z
    p4 = (p3 - _SIXTH) / z
    return p1, p2, p3, p4


def phis_complex(z: complex) -> tuple[complex, complex, complex, complex]:
    """(phi1, phi2, phi3, phi4)(z) for a complex ``z`` (as ``integrator.phis``)."""
    if abs(z) < 0.6:
        p4 = complex(_PHI4_SERIES14[13], 0.0)
        for j in range(12, -1, -1):
            p4 = p4 * z + _PHI4_SERIES14[j]
        p3 = _SIXTH + z * p4
        p2 = 0.5 + z * p3
        p1 = 1.0 + z * p2
        return p1, p2, p3, p4
    e = cmath.exp(z)
    p1 = (e - 1.0) / z
    p2 = (p1 - 1.0) / z
    p3 = (p2 - 0.5) / z
    p4 = (p3 - _SIXTH) / z
    return p1, p2, p3, p4


def rates(c: Consts, y: tuple[float, ...]) -> tuple[float, ...]:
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
    if c[22] == 0.0:
        return v, fv, fz, fpt, 0.0, c[23] * (c[25] - ct), 0.0
    sx = xmax - x
    dp = pl - cl
    qr = 0.5 * gl * (dp + math.sqrt(dp * dp + band2))
    fpl = (ql - qr + al * v - ll * pl) / (c[20] * sx + c[21] if sx > 0.0 else c[21])
    return v, fv, fz, fpt, fpl, c[23] * (c[25] - ct), c[24] * (c[26] - cl)


def no_decomposition(y: tuple[float, ...]) -> Decomposition:
    """What :func:`decompose` returns where its structure does not hold (typed as a success)."""
    return (False, y, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, [_NO_EIGEN], _ZERO4, _ZERO4, False, False)  # fmt: skip


def decompose(c: Consts, y: tuple[float, ...]) -> Decomposition:
    """Rates, Jacobian entries and eigen-decomposition at ``y``; ``dec[0]`` False where they do
    not hold."""
    (m, s0, s1, s2, fc, dfs, ivs2, at, al, qt, ql, gtc, glc, lt, ll, band2, xmin, xmax,
     cts, ctb, cls, clb, cylf, rt, rl, ctt, clt) = c  # fmt: skip
    cyl = cylf != 0.0
    x, v, z, pt, pl, ct, cl = y
    av = v if v >= 0.0 else -v
    e = math.exp(-v * v * ivs2)
    gs = fc + dfs * e
    a0 = av * s0 / gs
    fz = v - a0 * z
    force = at * pt - al * pl - s0 * z
    fv = (force - s1 * fz - s2 * v) / m
    sgn = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
    if sgn == 0.0:
        sgn = 1.0 if force > 0.0 else (-1.0 if force < 0.0 else 0.0)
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
        return no_decomposition(y)  # a bristle at its steady deflection: not a spoke (general path)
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
        bcl, pole = bl, dl
    else:  # direct load without a lag: the load pressure is a constant
        sl, bl, dl, exl, gl, fpl, fcl = 1e-12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        bc, d = (bcz, -bt, 0.0), (dz, dt, FAR_POLE)
        bcl, pole = 0.0, FAR_POLE
    ok, lam_s, slow = roots(a, bc, d, cyl)
    if not ok:
        return no_decomposition(y)
    lams = [complex(lam_s, 0.0)]
    sizes = [abs(lam_s)]
    diffs = [(complex(lam_s - dz, 0.0), complex(lam_s - dt, 0.0), complex(lam_s - dl, 0.0))]
    # near a pole: |r - d_j| <= 1e-3 |d_j| (every d_j <= 0: the chambers' and bristle's decay)
    near_z, near_t, near_l = 1e-3 * (1e-9 - dz), 1e-3 * (1e-9 - dt), 1e-3 * (1e-9 + abs(pole))
    for r in slow:
        if abs(r - dz) <= near_z or abs(r - dt) <= near_t or abs(r - pole) <= near_l:
            ok, li, dif = anchored(a, bc, d, r)  # near a pole: keep c_j / (lambda - d_j)'s digits
        else:
            ok, li = polish3(a, bcz, -bt, bcl, dz, dt, pole, r)
            dif = (li - dz, li - dt, li - dl)
        if not ok:
            return no_decomposition(y)
        size = abs(li)
        for j in range(len(lams)):  # distinct: a polished guess may have found another's root
            if abs(li - lams[j]) <= _MIN_SEPARATION * (size + sizes[j] + 1e-3):
                return no_decomposition(y)
        lams.append(li)
        sizes.append(size)
        diffs.append(dif)
    mut, mul = -rt, -rl
    # the drivers' right eigenvectors: core part of (J - mu) w = -g e_chamber
    wt = wl = _ZERO4
    has_wt = mut != 0.0
    has_wl = cyl and mul != 0.0
    if has_wt:
        sm = a - mut - bcz / (dz - mut) + bt / (dt - mut) - (bl / (dl - mut) if cyl else 0.0)
        wv = bt * gt / ((dt - mut) * sm)
        wt = (wv, -cz * wv / (dz - mut), (wv - gt) / (dt - mut), -wv / (dl - mut) if cyl else 0.0)
    if has_wl:
        sm = a - mul - bcz / (dz - mul) + bt / (dt - mul) - bl / (dl - mul)
        wv = bl * gl / ((dl - mul) * sm)
        wl = (wv, -cz * wv / (dz - mul), wv / (dt - mul), (-gl - wv) / (dl - mul))
    eig = []
    for i in range(len(lams)):
        li, size = lams[i], sizes[i]
        e0, e1, e2 = diffs[i]
        rz, lz = cz / e0, bz / e0
        rtt, ltt = -1.0 / e1, bt / e1
        if cyl:
            rll, lll = 1.0 / e2, bl / e2
        else:
            rll, lll = 0j, 0j
        norm = 1.0 + rz * lz + rtt * ltt + rll * lll
        # |w|^2 |l|^2 (the squares of a real eigenvector's entries)
        sr = (
            1.0
            + (rz.real * rz.real + rz.imag * rz.imag)
            + (rtt.real * rtt.real + rtt.imag * rtt.imag)
            + (rll.real * rll.real + rll.imag * rll.imag)
        )
        sn = (
            1.0
            + (lz.real * lz.real + lz.imag * lz.imag)
            + (ltt.real * ltt.real + ltt.imag * ltt.imag)
            + (lll.real * lll.real + lll.imag * lll.imag)
        )
        if norm == 0.0 or sr * sn > (_MAX_CONDITION * abs(norm)) ** 2:
            return no_decomposition(y)
        inv = 1.0 / norm  # l / (l . w): the projections need no division
        ldt = ldl = 0j
        if has_wt:  # apart from the valve lags' eigenvalues: their terms divide by it
            dm = li - mut
            if abs(dm) <= _MIN_SEPARATION * (size - mut):
                return no_decomposition(y)
            ldt = ltt * gt / dm * inv
        if has_wl:
            dm = li - mul
            if abs(dm) <= _MIN_SEPARATION * (size - mul):
                return no_decomposition(y)
            ldl = lll * gl / dm * inv
        eig.append((li, rz, rtt, rll, inv, lz * inv, ltt * inv, lll * inv, ldt, ldl))
    f0 = (v, fv, fz, fpt, fpl, fct, fcl)
    return (True, f0, st, sl, a, bz, bt, bl, cz, dz, dt, dl, ext, exl, gt, gl, mut, mul, eig,
            wt, wl, has_wt, has_wl)  # fmt: skip


def stage(
    c: Consts, dec: Decomposition, y: tuple[float, ...], h: float
) -> tuple[tuple[float, ...], float]:
    """One exprb32 substep of length ``h`` from ``y``: the new state and its error (metres)."""
    (_ok, f0, st, sl, a, bz, bt, bl, cz, dz, dt, dl, ext, exl, gt, gl, mut, mul, eig,
     wt, wl, has_wt, has_wl) = dec  # fmt: skip
    x, v, z, pt, pl, ct, cl = y
    fv, fz = f0[1], f0[2]
    fst, fsl, fdt, fdl = f0[3] * st, f0[4] * sl, f0[5] * st, f0[6] * sl
    g1t, g1l = ext * v, exl * v  # the chambers' drift with the stroke, linear in time
    h2 = h * h
    # ---- stage: U - y0 = h phi1 f0 + h^2 phi2 g1; x picks up h^2 phi2 f0 + h^3 phi3 g1 --------
    dv = dsz = dst = dsl = 0j
    dx = complex(h * v, 0.0)
    ph = []
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9 = _PHI4_SERIES
    for li, rz, rtt, rll, lv, lz, ltt, lll, ldt, ldl in eig:
        if li.imag != 0.0:  # an oscillatory pair
            hc = h * li
            if hc.real > 40.0:
                return y, _INF
            p1, p2, p3, p4 = phis_complex(hc)
        else:
            hl = h * li.real
            if -0.25 < hl < 0.25:  # phi4's series to z^9 (1e-17), the others from it
                q4 = k0 + hl * (k1 + hl * (k2 + hl * (k3 + hl * (k4 + hl * (k5 + hl * (k6 + hl * (
                    k7 + hl * (k8 + hl * k9))))))))  # fmt: skip
                q3 = _SIXTH + hl * q4
                q2 = 0.5 + hl * q3
                q1 = 1.0 + hl * q2
            elif hl > 40.0:
                return y, _INF
            else:  # phi_k(z) = (phi_{k-1}(z) - 1/(k-1)!) / z: 1e-12 at |z| = 0.25, where used
                q1 = (math.exp(hl) - 1.0) / hl
                q2 = (q1 - 1.0) / hl
                q3 = (q2 - 0.5) / hl
                q4 = (q3 - _SIXTH) / hl
            p1, p2, p3, p4 = complex(q1, 0.0), complex(q2, 0.0), complex(q3, 0.0), complex(q4, 0.0)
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
    pt3 = pt4 = pl3 = pl4 = 0.0
    if has_wt:
        p1r, p2r, pt3, pt4 = phis_real(h * mut)
        ddt = h * p1r * fdt
        dv += ddt * wt[0]
        dsz += ddt * wt[1]
        dst += ddt * wt[2]
        dsl += ddt * wt[3]
        dx += h2 * p2r * fdt * wt[0]
    if has_wl:
        p1r, p2r, pl3, pl4 = phis_real(h * mul)
        ddl = h * p1r * fdl
        dv += ddl * wl[0]
        dsz += ddl * wl[1]
        dst += ddl * wl[2]
        dsl += ddl * wl[3]
        dx += h2 * p2r * fdl * wl[0]
    dvr, dszr, dstr, dslr, dxr = dv.real, dsz.real, dst.real, dsl.real, dx.real
    u = (x + dxr, v + dvr, z + dszr, pt + dstr / st, pl + dslr / sl, ct + ddt / st, cl + ddl / sl)
    fu = rates(c, u)
    # ---- nonlinear remainder at the stage end: f(U) - f(y0) - J (U - y0), scaled --------------
    rv = fu[1] - fv - a * dvr - bz * dszr - bt * dstr - bl * dslr
    rsz = fu[2] - fz - cz * dvr - dz * dszr
    rst = (fu[3] - f0[3]) * st + dvr - dt * dstr - ext * dxr - gt * ddt
    rsl = (fu[4] - f0[4]) * sl - dvr - dl * dslr - exl * dxr - gl * ddl if c[22] != 0.0 else 0.0
    rdt = (fu[5] - f0[5]) * st - mut * ddt
    rdl = (fu[6] - f0[6]) * sl - mul * ddl
    # ---- correction 2 h phi3(hJ) D (x: 2 h^2 phi4), the error estimate ------------------------
    cv = csz = cst = csl = cx = 0j
    for i in range(len(eig)):
        _li, rz, rtt, rll, lv, lz, ltt, lll, ldt, ldl = eig[i]
        p3, p4 = ph[i]
        al_ = lv * rv + lz * rsz + ltt * rst + lll * rsl + ldt * rdt + ldl * rdl
        coef = 2.0 * h * p3 * al_
        cv += coef
        csz += coef * rz
        cst += coef * rtt
        csl += coef * rll
        cx += 2.0 * h2 * p4 * al_
    cdt = cdl = 0.0
    if has_wt:
        cdt = 2.0 * h * pt3 * rdt
        cv += cdt * wt[0]
        csz += cdt * wt[1]
        cst += cdt * wt[2]
        csl += cdt * wt[3]
        cx += 2.0 * h2 * pt4 * rdt * wt[0]
    if has_wl:
        cdl = 2.0 * h * pl3 * rdl
        cv += cdl * wl[0]
        csz += cdl * wl[1]
        cst += cdl * wl[2]
        csl += cdl * wl[3]
        cx += 2.0 * h2 * pl4 * rdl * wl[0]
    cvr, cszr, cstr, cslr, cxr = cv.real, csz.real, cst.real, csl.real, cx.real
    err = max(abs(cxr), 0.1 * abs(cvr), abs(cszr), abs(cstr), abs(cslr), abs(cdt), abs(cdl))
    if not err < _INF:
        return y, _INF
    out = (u[0] + cxr, u[1] + cvr, u[2] + cszr, u[3] + cstr / st, u[4] + cslr / sl,
           u[5] + cdt / st, u[6] + cdl / sl)  # fmt: skip
    return out, err


def run(
    c: Consts,
    y: tuple[float, ...],
    s: float,
    dt_s: float,
    hs: float,
    tolerance_m: float,
    lower_m: float,
    upper_m: float,
    min_substep_s: float,
) -> tuple[tuple[float, ...], float, float, int]:
    """Free substeps from ``s`` toward ``dt_s`` as ``compressible.advance`` takes them; ``c``:
    :func:`constants` and the interval's cracking targets, ``y`` the 7 states.

    Returns (state, time reached, next substep, substeps taken). It stops early, before the
    substep concerned, where the decomposition does not hold or the stroke's end is crossed.
    """
    n = 0
    while s < dt_s:
        dec = decompose(c, y)
        if not dec[0]:
            break
        rest = dt_s - s
        if hs > 0.8 * rest:
            hs = rest  # no sliver of a substep at the end
        while True:
            y1, err = stage(c, dec, y, hs)
            if err <= tolerance_m or hs <= min_substep_s:
                break
            hs *= max(0.1, 0.8 * (tolerance_m / err) ** _THIRD) if err < _INF else 0.1
        if not lower_m <= y1[0] <= upper_m:
            break  # an end stop inside the substep: the caller finds it
        y = y1
        s += hs
        n += 1
        hs *= 5.0 if err <= 1e-4 * tolerance_m else min(5.0, 0.9 * (tolerance_m / err) ** _THIRD)
    return y, s, hs, n
