"""One substep of the free plant: exponential Rosenbrock (exprb32) solved in closed form.

Pure numerics, no I/O. The free plant (eqs. 1-4 with the valve pressures as known decaying
exponentials) is, with y = (v, z),

    z' = v - n(v, z),            n(v, z) = a(v) z,  a(v) = |v| / g(v)
    v' = b(s) - (sigma0 z + sigma1 z' + sigma2 v) / m,   b(s) = b0 + b1 e^{-r1 s} + b2 e^{-r2 s}
    x' = v

The only nonlinearity is n. Linearising n at the start of the substep gives a linear system with
constant coefficients y' = A y + c + e_v (b1 e^{-r1 s} + b2 e^{-r2 s}), which is solved *exactly*:
the decaying exponentials by their particular solutions, the rest through phi-functions of the 2x2
matrix A (eigen-decomposition, closed form). That is the exponential Rosenbrock-Euler stage; the
stiff mode m/(sigma1 + sigma2) (40-50 us) is exact for any substep length. The third-order
correction of exprb32 (Hochbruck & Ostermann, "Exponential integrators", Acta Numerica 2010,
section 2.4) adds 2 h phi3(hA) D with D the nonlinear remainder at the end of the stage; that term
is also the error estimate (of the second-order stage) that the caller uses to choose substeps.
The position rides along exactly: x picks up h^2 phi2(hA) and 2 h^2 phi4(hA) of the same vectors.
"""

from __future__ import annotations

import cmath
import math
from typing import Any

_INV_FACT = (1.0, 1.0, 0.5, 1.0 / 6.0, 1.0 / 24.0)
#: 1/(j+4)! for the series of phi4, j = 0..13
_PHI4_SERIES = tuple(1.0 / math.factorial(j + 4) for j in range(14))


#: float or complex (the phi-functions of complex eigenvalues are complex)
Phi = Any


def phis(z: Phi) -> tuple[Phi, Phi, Phi, Phi]:
    """(phi1, phi2, phi3, phi4)(z), phi_k(z) = sum_j z^j / (j + k)!; float or complex ``z``."""
    if abs(z) < 0.6:
        p4 = _PHI4_SERIES[13]
        for c in _PHI4_SERIES[12::-1]:
            p4 = p4 * z + c
        p3 = _INV_FACT[3] + z * p4
        p2 = 0.5 + z * p3
        p1 = 1.0 + z * p2
        return p1, p2, p3, p4
    e = cmath.exp(z) if isinstance(z, complex) else math.exp(z)
    p1 = (e - 1.0) / z
    p2 = (p1 - 1.0) / z
    p3 = (p2 - 0.5) / z
    p4 = (p3 - _INV_FACT[3]) / z
    return p1, p2, p3, p4


class PlantConstants:
    """Per-rig constants of the substep, precomputed once (all divided by the mass)."""

    __slots__ = ("dfs", "fc", "inv_vs2", "s0", "s0m", "s1m", "s2m")

    def __init__(
        self,
        mass_kg: float,
        sigma0: float,
        sigma1: float,
        sigma2: float,
        coulomb_N: float,
        stiction_N: float,
        stribeck_m_per_s: float,
    ) -> None:
        self.s0 = sigma0
        self.s0m = sigma0 / mass_kg
        self.s1m = sigma1 / mass_kg
        self.s2m = sigma2 / mass_kg
        self.fc = coulomb_N
        self.dfs = stiction_N - coulomb_N
        self.inv_vs2 = 1.0 / (stribeck_m_per_s * stribeck_m_per_s)

    def a_of(self, v: float) -> float:
        """a(v) = |v| / g(v) (1/s)."""
        return abs(v) * self.s0 / (self.fc + self.dfs * math.exp(-v * v * self.inv_vs2))


def step(
    k: PlantConstants,
    x0: float,
    v0: float,
    z0: float,
    h: float,
    b0: float,
    b1: float,
    r1: float,
    b2: float,
    r2: float,
) -> tuple[float, float, float, float]:
    """Advance the free plant by ``h``: returns (x, v, z, error estimate in metres).

    ``b0 + b1 e^{-r1 s} + b2 e^{-r2 s}`` is (u - F)/m over the substep (r = 0 means no term).
    The error estimate is max(|dx|, |dz|, |dv| * slow time constant) of the third-order term.
    """
    s0m, s1m, s2m = k.s0m, k.s1m, k.s2m
    # ---- linearise n(v, z) = a(v) z at (v0, z0) -------------------------------------------------
    e = math.exp(-v0 * v0 * k.inv_vs2)
    gs = k.fc + k.dfs * e  # sigma0 g(v0)
    sgn = (v0 > 0.0) - (v0 < 0.0)
    if sgn == 0:  # at rest: take the side the plant is about to move to
        acc = b0 + b1 + b2 - s0m * z0
        sgn = (acc > 0.0) - (acc < 0.0)
    a0 = abs(v0) * k.s0 / gs
    da = k.s0 * (sgn / gs + abs(v0) * k.dfs * e * 2.0 * v0 * k.inv_vs2 / (gs * gs))
    kap = 1.0 - da * z0
    d = da * z0 * v0
    # y' = A y + c (+ exponentials on v)
    a11 = -s1m * kap - s2m
    a12 = -s0m + s1m * a0
    a21 = kap
    a22 = -a0
    c_v = b0 - s1m * d
    c_z = d
    # ---- exponential particular solutions w e^{-r s}: (A + r I) w = -(beta, 0) -----------------
    w1v = w1z = w2v = w2z = 0.0
    if b1:
        m11 = a11 + r1
        m22 = a22 + r1
        dm = m11 * m22 - a12 * a21
        if abs(dm) < 1e-12 * (abs(m11 * m22) + abs(a12 * a21)):
            r1 *= 1.0 + 1e-7
            m11, m22 = a11 + r1, a22 + r1
            dm = m11 * m22 - a12 * a21
        w1v = -b1 * m22 / dm
        w1z = b1 * a21 / dm
    if b2:
        m11 = a11 + r2
        m22 = a22 + r2
        dm = m11 * m22 - a12 * a21
        if abs(dm) < 1e-12 * (abs(m11 * m22) + abs(a12 * a21)):
            r2 *= 1.0 + 1e-7
            m11, m22 = a11 + r2, a22 + r2
            dm = m11 * m22 - a12 * a21
        w2v = -b2 * m22 / dm
        w2z = b2 * a21 / dm
    tv = v0 - w1v - w2v  # homogeneous-plus-constant part at s = 0
    tz = z0 - w1z - w2z
    g_v = a11 * tv + a12 * tz + c_v
    g_z = a21 * tv + a22 * tz + c_z
    # ---- eigenvalues of A ---------------------------------------------------------------------
    tr = a11 + a22
    det = a11 * a22 - a12 * a21
    mu = 0.5 * tr
    q = mu * mu - det
    if abs(q) < 1e-14 * mu * mu:
        q = 1e-14 * mu * mu if q >= 0.0 else -1e-14 * mu * mu
    sq: Phi
    l1: Phi
    l2: Phi
    if q > 0.0:
        sq = math.sqrt(q)
        l1 = mu - sq if mu < 0.0 else mu + sq  # the larger in magnitude
        l2 = det / l1 if l1 != 0.0 else 0.0
        slow = abs(l2)
        cplx = False
    else:
        sq = cmath.sqrt(q)
        l1 = mu - sq
        l2 = mu + sq
        slow = abs(mu)
        cplx = True
    if h * (l1.real if cplx else l1) > 40.0 or h * (l2.real if cplx else l2) > 40.0:
        return x0, v0, z0, math.inf  # a growing mode (break-away) too long for this substep
    inv = 1.0 / (l1 - l2)
    # phi(hA) q = phi(h l1) Q1 + phi(h l2) (q - Q1),  Q1 = (A - l2) q / (l1 - l2)
    p11, p21, p31, p41 = phis(h * l1)
    p12, p22, p32, p42 = phis(h * l2)
    q1v = ((a11 - l2) * g_v + a12 * g_z) * inv
    q1z = (a21 * g_v + (a22 - l2) * g_z) * inv
    q2v = g_v - q1v
    q2z = g_z - q1z
    e1 = math.exp(-r1 * h) if b1 else 0.0
    e2 = math.exp(-r2 * h) if b2 else 0.0
    hv = p11 * q1v + p12 * q2v  # phi1(hA) g, v and z
    hz = p11 * q1z + p12 * q2z
    xv = p21 * q1v + p22 * q2v  # phi2(hA) g, v
    if cplx:
        hv, hz, xv = hv.real, hz.real, xv.real
    v2 = tv + h * hv + w1v * e1 + w2v * e2
    z2 = tz + h * hz + w1z * e1 + w2z * e2
    x2 = x0 + h * tv + h * h * xv
    if b1:
        x2 -= w1v * math.expm1(-r1 * h) / r1
    if b2:
        x2 -= w2v * math.expm1(-r2 * h) / r2
    # ---- exprb32 correction: 2 h phi3(hA) D, D = remainder of n at the stage end ---------------
    n_true = k.a_of(v2) * z2
    n_lin = a0 * z2 + da * z0 * (v2 - v0)
    dz_ = n_lin - n_true  # z' remainder; v' remainder is -s1m times it
    dv_ = -s1m * dz_
    r1v = ((a11 - l2) * dv_ + a12 * dz_) * inv
    r1z = (a21 * dv_ + (a22 - l2) * dz_) * inv
    r2v = dv_ - r1v
    r2z = dz_ - r1z
    cv = 2.0 * h * (p31 * r1v + p32 * r2v)
    cz = 2.0 * h * (p31 * r1z + p32 * r2z)
    cx = 2.0 * h * h * (p41 * r1v + p42 * r2v)
    if cplx:
        cv, cz, cx = cv.real, cz.real, cx.real
    err = abs(cx)
    if abs(cz) > err:
        err = abs(cz)
    ev = abs(cv) / (
        slow if slow > 10.0 else 10.0
    )  # velocity error x min(slow time constant, 0.1 s)
    if ev > err:
        err = ev
    return x2 + cx, v2 + cv, z2 + cz, err
