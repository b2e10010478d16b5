"""The compressible plant's substep without a general eigen-solver: its Jacobian is an arrowhead.

Pure numerics, no I/O. In (v, z, p_t, p_l) the Jacobian of ``compressible.derivative`` has a
full speed row and column and is diagonal elsewhere (bristle and chambers act on each other only
through the speed). The cracking pressures (c_t, c_l), and a bristle at its steady deflection,
are linear lags feeding one row each (block triangular: "drivers"); the position is the integral
of the speed, its small effect on the chambers through C(x) a forcing linear in time. So the
eigenvalues are the roots of ``F(lambda) = lambda - a - sum_j b_j c_j / (lambda - d_j)`` (a, b, c,
d: the speed's entry, row, column, the diagonal): the stiff root by Newton from ``a``, the slow
ones from the backward-deflated polynomial, Newton-polished (near a pole on their offset from it)
and verified. Eigenvectors are closed forms: ``w = (1, c_j / (lambda - d_j))``, ``l = (1, b_j /
(lambda - d_j))``, ``l . w = F'(lambda)``. The same exprb32 substep as the general 7x7 path (same
stage, correction and error estimate; C(x) follows the stroke as a forcing linear in time
instead of a Jacobian column, within half the local tolerance), at less cost. ``decompose``
returns None where the structure does not hold (end stop, no driven group, a direct load with a
lag, clustered or ill-conditioned eigenvalues): the caller then takes the general decomposition.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from rig_emulator.integrator import phis

if TYPE_CHECKING:
    from rig_emulator.compressible import Interval

#: an eigenvalue or eigenvector entry: float, or complex for an oscillatory pair
Num = Any
_MAX_CONDITION = 1e8
_MIN_SEPARATION = 1e-7


class Arrowhead:
    """The eigen-decomposition of one substep start's scaled Jacobian (see the module)."""

    __slots__ = ("a", "b", "c", "d", "drv", "ex", "lam", "left", "norm", "right", "spokes")

    def __init__(self) -> None:
        self.spokes: list[int] = []  # state indices of the spokes (z, p_t[, p_l])
        self.a = 0.0
        self.b: list[float] = []
        self.c: list[float] = []
        self.d: list[float] = []
        self.ex: list[float] = []  # d(spoke)/dx, scaled
        #: drivers: (state index, spoke position it feeds, coupling g, eigenvalue mu,
        #: core part of its right eigenvector (v, spokes...))
        self.drv: list[tuple[int, int, float, float, list[Num]]] = []
        self.lam: list[Num] = []
        self.right: list[list[Num]] = []  # per core eigenvalue: spoke entries (v entry is 1)
        self.left: list[list[Num]] = []  # per core eigenvalue: spokes, then drivers
        self.norm: list[Num] = []  # l . w


def _newton(ah: Arrowhead, lam: Num) -> Num:
    """Newton on the characteristic polynomial p = F prod(x - d), evaluated in product form."""
    a, b, c, d = ah.a, ah.b, ah.c, ah.d
    n = len(d)
    for _ in range(10):
        f = lam - a
        df = 1.0
        inv = 0.0
        for i in range(n):
            r = 1.0 / (lam - d[i])
            t = b[i] * c[i] * r
            f -= t
            df += t * r
            inv += r
        den = df + f * inv
        if den == 0.0:
            break
        step = f / den
        lam -= step
        if abs(step) <= 1e-13 * abs(lam):
            break
    return lam


def _anchored(ah: Arrowhead, bc: list[float], r: Num) -> tuple[Num, list[Num]] | None:
    """A slow root polished, with its differences lambda - d_k, verified; None: not a root.

    Near a pole (a spoke almost decoupled from the speed) lambda = d_j + delta with delta tiny:
    delta is solved for directly, delta G(delta) = b_j c_j, so c_j / (lambda - d_j) keeps its
    digits; elsewhere Newton on the characteristic polynomial.
    """
    d = ah.d
    n = len(d)
    j = 0
    for i in range(1, n):
        if abs(r - d[i]) < abs(r - d[j]):
            j = i
    diffs: list[Num]
    if abs(r - d[j]) <= 1e-3 * (abs(d[j]) + 1e-9):
        delta: Num = r - d[j]
        for _ in range(8):
            g = d[j] + delta - ah.a
            dg = 1.0
            for i in range(n):
                if i != j:
                    t = bc[i] / ((d[j] - d[i]) + delta)
                    g -= t
                    dg += t / ((d[j] - d[i]) + delta)
            dh = g + delta * dg
            if dh == 0.0:
                break
            step = (delta * g - bc[j]) / dh
            delta -= step
            if abs(step) <= 1e-14 * abs(delta):
                break
        lam = d[j] + delta
        diffs = [delta if i == j else (d[j] - d[i]) + delta for i in range(n)]
        if _residual_ok(ah, bc, diffs, lam):
            return lam, diffs
    lam = _newton(ah, r)
    diffs = [lam - q for q in d]
    return (lam, diffs) if _residual_ok(ah, bc, diffs, lam) else None


def _residual_ok(ah: Arrowhead, bc: list[float], diffs: list[Num], lam: Num) -> bool:
    """F(lambda) = 0 to rounding, with the differences lambda - d_j as given."""
    f = lam - ah.a
    size = abs(lam) + abs(ah.a)
    for q, dn in zip(bc, diffs, strict=True):
        if dn == 0.0:
            return False
        t = q / dn
        f -= t
        size += abs(t)
    return bool(abs(f) <= 1e-9 * size)


def _roots_quadratic(b1: float, b0: float) -> list[Num]:
    disc = b1 * b1 - 4.0 * b0
    if disc >= 0.0:
        r = -0.5 * (b1 + math.copysign(math.sqrt(disc), b1))
        return [r, b0 / r] if r != 0.0 else [0.0, -b1]
    s = cmath.sqrt(disc)
    return [0.5 * (-b1 + s), 0.5 * (-b1 - s)]


def _roots_cubic(c2: float, c1: float, c0: float) -> list[Num]:
    """Roots of x^3 + c2 x^2 + c1 x + c0: one real root (Cardano, Newton-polished), deflated."""
    p = c1 - c2 * c2 / 3.0
    q = 2.0 * c2**3 / 27.0 - c2 * c1 / 3.0 + c0
    disc = 0.25 * q * q + p**3 / 27.0
    if disc >= 0.0:
        s = math.sqrt(disc)
        u, w = -0.5 * q + s, -0.5 * q - s
        t = math.copysign(abs(u) ** (1.0 / 3.0), u) + math.copysign(abs(w) ** (1.0 / 3.0), w)
    else:
        r = math.sqrt(-p / 3.0)
        t = 2.0 * r * math.cos(math.acos(max(-1.0, min(1.0, -0.5 * q / r**3))) / 3.0)
    x = t - c2 / 3.0
    for _ in range(3):
        dfx = (3.0 * x + 2.0 * c2) * x + c1
        if dfx == 0.0:
            break
        x -= (((x + c2) * x + c1) * x + c0) / dfx
    e1 = c2 + x  # deflated: x^2 + e1 x + e0
    return [x, *_roots_quadratic(e1, c1 + x * e1)]


def decompose(k: Interval, jac: list[list[float]], scale: list[float]) -> Arrowhead | None:
    """The arrowhead decomposition of the scaled Jacobian, or None (use the general one)."""
    if k.stop or not k.n or (not k.cylinder and k.rl):
        return None
    ah = Arrowhead()
    jv = jac[1]
    a = ah.a = jv[1]
    # a bristle at its steady deflection (dz'/dv = 0) is driven by nothing: a driver of v
    spokes = ([2] if jac[2][1] != 0.0 else []) + ([3, 4] if k.cylinder else [3])
    ah.spokes = spokes
    b = ah.b = [jv[j] / scale[j] for j in spokes]
    c = ah.c = [jac[j][1] * scale[j] for j in spokes]
    d = ah.d = [jac[j][j] for j in spokes]
    ah.ex = [jac[j][0] * scale[j] for j in spokes]
    bc = [b[i] * c[i] for i in range(len(b))]
    if 0.0 in bc:
        return None
    # the stiff root: Newton from a; then the deflated characteristic polynomial's roots
    lam_s = _newton(ah, a + sum(bc[i] / (a - d[i]) for i in range(len(d))))
    if isinstance(lam_s, complex) or not math.isfinite(lam_s):
        return None
    # backward deflation (from the constant term: stable for the largest root)
    if len(d) == 3:
        d0, d1, d2 = d
        e1, e2, e3 = d0 + d1 + d2, d0 * d1 + d0 * d2 + d1 * d2, d0 * d1 * d2
        p1 = -e3 - a * e2 + bc[0] * (d1 + d2) + bc[1] * (d0 + d2) + bc[2] * (d0 + d1)
        p0 = a * e3 - bc[0] * d1 * d2 - bc[1] * d0 * d2 - bc[2] * d0 * d1
        q0 = -p0 / lam_s
        q1 = (q0 - p1) / lam_s
        q2 = (q1 - (e2 + a * e1 - bc[0] - bc[1] - bc[2])) / lam_s
        slow = _roots_cubic(q2, q1, q0)
    elif len(d) == 1:
        slow = [(a * d[0] - bc[0]) / lam_s]
    else:
        d0, d1 = d
        p0 = -a * d0 * d1 + bc[0] * d1 + bc[1] * d0
        q0 = -p0 / lam_s
        q1 = (q0 - (d0 * d1 + a * (d0 + d1) - bc[0] - bc[1])) / lam_s
        slow = _roots_quadratic(q1, q0)
    roots: list[tuple[Num, list[Num]]] = [(lam_s, [lam_s - q for q in d])]
    for r in slow:
        root = _anchored(ah, bc, r)
        if root is None:
            return None
        roots.append(root)
    for i in range(1, len(roots)):
        li = roots[i][0]
        for m in range(i):
            lj = roots[m][0]
            if abs(li - lj) <= _MIN_SEPARATION * (abs(li) + abs(lj) + 1e-3):
                return None
    n = len(d)
    for li, diffs in roots:
        right = [c[i] / diffs[i] for i in range(n)]
        left = [b[i] / diffs[i] for i in range(n)]
        norm = 1.0
        sr = sl = 1.0
        for i in range(n):
            norm += right[i] * left[i]
            sr += abs(right[i]) ** 2
            sl += abs(left[i]) ** 2
        if norm == 0.0 or sr * sl > (_MAX_CONDITION * abs(norm)) ** 2:
            return None
        ah.lam.append(li)
        ah.right.append(right)
        ah.left.append(left)
        ah.norm.append(norm)
    # drivers: the relief valves' cracking pressures (eigenvalue -r, feeding one chamber) and a
    # steady bristle (feeding the speed, pos -1)
    drivers = [(q, spokes.index(j)) for q, j in ((5, 3), (6, 4)) if j in spokes]
    if spokes[0] != 2:
        drivers.append((2, -1))
    for q, pos in drivers:
        mu = jac[q][q]
        if mu == 0.0:
            continue  # constant over the interval: no motion of its own
        for li in ah.lam:
            if abs(li - mu) <= _MIN_SEPARATION * (abs(li) + abs(mu)):
                return None
        row = 1 if pos < 0 else spokes[pos]
        g = jac[row][q] * scale[row] / scale[q]
        # core part of (J - mu) w = -g e_row
        sm = a - mu
        for i in range(n):
            sm -= bc[i] / (d[i] - mu)
        wv = -g / sm if pos < 0 else b[pos] * g / ((d[pos] - mu) * sm)
        w = [wv] + [((-g if i == pos else 0.0) - c[i] * wv) / (d[i] - mu) for i in range(n)]
        ah.drv.append((q, pos, g, mu, w))
        for i, li in enumerate(ah.lam):
            ah.left[i].append((1.0 if pos < 0 else ah.left[i][pos]) * g / (li - mu))
    for i, norm in enumerate(ah.norm):  # l / (l . w): the projections need no division
        ah.left[i] = [q / norm for q in ah.left[i]]
    return ah


def step(
    k: Interval,
    ah: Arrowhead,
    y: list[float],
    f0: list[float],
    h: float,
    scale: list[float],
    derivative: Callable[[Interval, list[float]], tuple[list[float], Any]],
) -> tuple[list[float], float]:
    """The exprb32 substep of ``rig_emulator.compressible.step`` on the arrowhead (same result).

    ``derivative`` is ``rig_emulator.compressible.derivative`` (passed in: no import cycle).
    """
    spokes, drv = ah.spokes, ah.drv
    ns = len(spokes)
    v0 = y[1]
    fv = f0[1]
    fsp = [f0[j] * scale[j] for j in spokes]
    fdr = [f0[q] * scale[q] for q, *_ in drv]
    g1 = [e * v0 for e in ah.ex]  # the chambers' drift with the stroke, linear in time
    ph = []
    for li in ah.lam:
        hl = h * li
        if hl.real > 40.0:
            return y, math.inf
        ph.append(phis(hl))
    phd = [phis(h * mu) for _q, _p, _g, mu, _w in drv]
    h2 = h * h
    # ---- stage: U - y0 = h phi1 f0 + h^2 phi2 g1; x picks up h^2 phi2 f0 + h^3 phi3 g1 --------
    dv: Num = 0.0
    dsp: list[Num] = [0.0] * ns
    dx: Num = h * v0
    for i in range(len(ah.lam)):
        left = ah.left[i]
        af = fv / ah.norm[i]
        ag = 0.0
        for n in range(ns):
            af += left[n] * fsp[n]
            ag += left[n] * g1[n]
        for m in range(len(drv)):
            af += left[ns + m] * fdr[m]
        p1, p2, p3, _p4 = ph[i]
        coef = h * p1 * af + h2 * p2 * ag
        dv += coef
        right = ah.right[i]
        for n in range(ns):
            dsp[n] += coef * right[n]
        dx += h2 * (p2 * af + h * p3 * ag)
    ddr = []
    for m, (_q, _pos, _g, _mu, w) in enumerate(drv):
        p1, p2, _p3, _p4 = phd[m]
        coef = h * p1 * fdr[m]
        ddr.append(coef)
        dv += coef * w[0]
        for n in range(ns):
            dsp[n] += coef * w[n + 1]
        dx += h2 * p2 * fdr[m] * w[0]
    dv, dx = dv.real, dx.real
    dsp = [q.real for q in dsp]
    ddr = [q.real for q in ddr]
    u = list(y)
    u[0] += dx
    u[1] += dv
    for n, j in enumerate(spokes):
        u[j] += dsp[n] / scale[j]
    for m, (q, *_r) in enumerate(drv):
        u[q] += ddr[m] / scale[q]
    fu, _ = derivative(k, u)
    # ---- nonlinear remainder at the stage end: f(U) - f(y0) - J (U - y0), scaled --------------
    rv = fu[1] - fv - ah.a * dv
    rsp = []
    for n, j in enumerate(spokes):
        rv -= ah.b[n] * dsp[n]
        rsp.append((fu[j] - f0[j]) * scale[j] - ah.c[n] * dv - ah.d[n] * dsp[n] - ah.ex[n] * dx)
    rdr = []
    for m, (q, pos, g, mu, _w) in enumerate(drv):
        if pos < 0:
            rv -= g * ddr[m]
        else:
            rsp[pos] -= g * ddr[m]
        rdr.append((fu[q] - f0[q]) * scale[q] - mu * ddr[m])
    # ---- correction 2 h phi3(hJ) D (x: 2 h^2 phi4), the error estimate ------------------------
    cv: Num = 0.0
    csp: list[Num] = [0.0] * ns
    cx: Num = 0.0
    for i in range(len(ah.lam)):
        left = ah.left[i]
        al = rv / ah.norm[i]
        for n in range(ns):
            al += left[n] * rsp[n]
        for m in range(len(drv)):
            al += left[ns + m] * rdr[m]
        _p1, _p2, p3, p4 = ph[i]
        coef = 2.0 * h * p3 * al
        cv += coef
        right = ah.right[i]
        for n in range(ns):
            csp[n] += coef * right[n]
        cx += 2.0 * h2 * p4 * al
    cdr = []
    for m, (_q, _pos, _g, _mu, w) in enumerate(drv):
        _p1, _p2, p3, p4 = phd[m]
        coef = 2.0 * h * p3 * rdr[m]
        cdr.append(coef)
        cv += coef * w[0]
        for n in range(ns):
            csp[n] += coef * w[n + 1]
        cx += 2.0 * h2 * p4 * rdr[m] * w[0]
    cv, cx = cv.real, cx.real
    err = max(abs(cx), 0.1 * abs(cv))
    u[0] += cx
    u[1] += cv
    for n, j in enumerate(spokes):
        cj = csp[n].real
        err = max(err, abs(cj))
        u[j] += cj / scale[j]
    for m, (q, *_r) in enumerate(drv):
        cq = cdr[m].real
        err = max(err, abs(cq))
        u[q] += cq / scale[q]
    if not math.isfinite(err):
        return y, math.inf
    return u, err
