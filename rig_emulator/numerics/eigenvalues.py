"""Roots of the secular equation of an arrowhead matrix: the eigenvalues of the compressible
substep's Jacobian (``rig_emulator.numerics.compressible_substep``).

Pure numerics, no I/O. ``F(lambda) = lambda - a - sum_j bc_j / (lambda - d_j)``: Newton on the
characteristic polynomial in product form (stopping once the root is verified), a slow root
polished on its offset from the nearest pole and verified, and the closed-form roots of the
deflated quadratic and cubic.

Part of the compiled kernel (``rig_emulator.numerics.compiled_kernel``): every function is
type-stable for numba. A result that may fail is ``(ok, value...)`` with the values typed as on
success; the slow roots are complex (imaginary part zero for a real one: the same digits as float
arithmetic); a function taking a root is compiled once for a float and once for a complex one.
"""

from __future__ import annotations

import math
from typing import Any

#: a root: float, or complex (the slow ones; zero imaginary part for a real root)
Num = Any
FAR_POLE = 1e300  # the pole of an absent spoke (its coupling is zero)


def polish3(
    a: float, q0: float, q1: float, q2: float, d0: float, d1: float, d2: float, lam: Num
) -> tuple[bool, Num]:
    """Newton on the characteristic polynomial p = F prod(x - d) (product form) from ``lam``,
    for three poles (two: ``q2 = 0``, ``d2`` far away); (found, root).

    Stops as soon as F(lambda) is zero to rounding (1e-13 of its terms; a root of the deflated
    polynomial usually is at once); not found if it is no root to 1e-9 after 12 steps, or hits a
    pole.
    """
    for _ in range(12):
        e0 = lam - d0
        e1 = lam - d1
        e2 = lam - d2
        if e0 == 0.0 or e1 == 0.0 or e2 == 0.0:
            return False, lam
        t0 = q0 / e0
        t1 = q1 / e1
        t2 = q2 / e2
        f = lam - a - t0 - t1 - t2
        if abs(f) <= 1e-13 * (abs(lam) + abs(a) + abs(t0) + abs(t1) + abs(t2)):
            return True, lam
        den = 1.0 + t0 / e0 + t1 / e1 + t2 / e2 + f * (1.0 / e0 + 1.0 / e1 + 1.0 / e2)
        if den == 0.0:
            break
        lam -= f / den
    diffs = (lam - d0, lam - d1, lam - d2)
    return residual_ok(a, (q0, q1, q2), diffs, lam), lam


def residual_ok(
    a: float, bc: tuple[float, float, float], diffs: tuple[Num, Num, Num], lam: Num
) -> bool:
    """F(lambda) = 0 to rounding, with the differences lambda - d_j as given."""
    f = lam - a
    size = abs(lam) + abs(a)
    for j in range(3):
        dn = diffs[j]
        if dn == 0.0:
            return False
        t = bc[j] / dn
        f -= t
        size += abs(t)
    return bool(abs(f) <= 1e-9 * size)


def anchored(
    a: float, bc: tuple[float, float, float], d: tuple[float, float, float], r: complex
) -> tuple[bool, complex, tuple[complex, complex, complex]]:
    """A slow root polished and verified, with its differences lambda - d_k: (found, root,
    differences). Three poles (two: the third's ``bc`` zero and its pole far away).

    Near a pole (a spoke almost decoupled from the speed) lambda = d_j + delta with delta tiny:
    delta is solved for directly, delta G(delta) = b_j c_j, so c_j / (lambda - d_j) keeps its
    digits; elsewhere Newton on the characteristic polynomial and the plain differences.
    """
    g0, g1, g2 = abs(r - d[0]), abs(r - d[1]), abs(r - d[2])
    j = (0 if g0 <= g2 else 2) if g0 <= g1 else (1 if g1 <= g2 else 2)
    gj = g0 if j == 0 else (g1 if j == 1 else g2)
    dj = d[j]
    if gj <= 1e-3 * (abs(dj) + 1e-9):
        ja, jb = (j + 1) % 3, (j + 2) % 3  # the other two, in cyclic order
        qj = bc[j]
        qa, qb = bc[ja], bc[jb]
        sa, sb = dj - d[ja], dj - d[jb]
        delta = r - dj
        for _ in range(8):
            ea, eb = sa + delta, sb + delta
            ta, tb = qa / ea, qb / eb
            g = dj + delta - a - ta - tb
            dh = g + delta * (1.0 + ta / ea + tb / eb)
            if dh == 0.0:
                break
            step = (delta * g - qj) / dh
            delta -= step
            if abs(step) <= 1e-14 * abs(delta):
                break
        ea, eb = sa + delta, sb + delta
        if j == 0:
            diffs = (delta, ea, eb)
        elif j == 1:
            diffs = (eb, delta, ea)
        else:
            diffs = (ea, eb, delta)
        if residual_ok(a, bc, diffs, dj + delta):
            return True, dj + delta, diffs
    ok, lam = polish3(a, bc[0], bc[1], bc[2], d[0], d[1], d[2], r)
    return ok, lam, (lam - d[0], lam - d[1], lam - d[2])


def roots_quadratic(b1: float, b0: float) -> list[complex]:
    """Roots of x^2 + b1 x + b0 (complex; a real pair has zero imaginary parts)."""
    disc = b1 * b1 - 4.0 * b0
    if disc >= 0.0:
        r = -0.5 * (b1 + math.copysign(math.sqrt(disc), b1))
        if r != 0.0:
            return [complex(r, 0.0), complex(b0 / r, 0.0)]
        return [complex(0.0, 0.0), complex(-b1, 0.0)]
    s = math.sqrt(-disc)  # the pair (-b1 +- i s) / 2
    return [complex(0.5 * -b1, 0.5 * s), complex(0.5 * -b1, 0.5 * -s)]


def roots_cubic(c2: float, c1: float, c0: float) -> list[complex]:
    """Roots of x^3 + c2 x^2 + c1 x + c0: one real root (Cardano, Newton-polished), deflated."""
    p = c1 - c2 * c2 / 3.0
    q = 2.0 * c2 * c2 * c2 / 27.0 - c2 * c1 / 3.0 + c0
    disc = 0.25 * q * q + p * p * p / 27.0
    if disc >= 0.0:
        s = math.sqrt(disc)
        t = math.cbrt(-0.5 * q + s) + math.cbrt(-0.5 * q - s)
    else:
        r = math.sqrt(-p / 3.0)
        t = 2.0 * r * math.cos(math.acos(max(-1.0, min(1.0, -0.5 * q / (r * r * r)))) / 3.0)
    x = t - c2 / 3.0
    for _ in range(3):
        dfx = (3.0 * x + 2.0 * c2) * x + c1
        if dfx == 0.0:
            break
        step = (((x + c2) * x + c1) * x + c0) / dfx
        x -= step
        if abs(step) <= 1e-15 * abs(x):
            break
    e1 = c2 + x  # deflated: x^2 + e1 x + e0
    pair = roots_quadratic(e1, c1 + x * e1)
    return [complex(x, 0.0), pair[0], pair[1]]


def roots(
    a: float, bc: tuple[float, float, float], d: tuple[float, float, float], three: bool
) -> tuple[bool, float, list[complex]]:
    """The stiff root (Newton from two fixed-point steps of ``a``, verified) and the slow ones of
    the backward-deflated characteristic polynomial (not yet polished): (found, stiff root, slow
    roots); not found: no stiff root. ``three``: three poles, else two (``bc[2] = 0``, ``d[2]``
    far away)."""
    q0, q1, q2 = bc
    d0, d1, d2 = d
    guess = a + q0 / (a - d0) + q1 / (a - d1) + q2 / (a - d2)
    guess = a + q0 / (guess - d0) + q1 / (guess - d1) + q2 / (guess - d2)
    ok, lam = polish3(a, q0, q1, q2, d0, d1, d2, guess)
    if not ok or not math.isfinite(lam) or lam == 0.0:
        return False, 0.0, [complex(0.0, 0.0)]
    if three:  # backward deflation (from the constant term: stable for the largest root)
        e2 = d0 * d1 + d0 * d2 + d1 * d2
        e3 = d0 * d1 * d2
        p1 = -e3 - a * e2 + q0 * (d1 + d2) + q1 * (d0 + d2) + q2 * (d0 + d1)
        p0 = a * e3 - q0 * d1 * d2 - q1 * d0 * d2 - q2 * d0 * d1
        k0 = -p0 / lam
        k1 = (k0 - p1) / lam
        k2 = (k1 - (e2 + a * (d0 + d1 + d2) - q0 - q1 - q2)) / lam
        return True, lam, roots_cubic(k2, k1, k0)
    k0 = (a * d0 * d1 - q0 * d1 - q1 * d0) / lam
    return True, lam, roots_quadratic((k0 - (d0 * d1 + a * (d0 + d1) - q0 - q1)) / lam, k0)
