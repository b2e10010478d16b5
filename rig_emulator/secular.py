"""Roots of the secular equation of an arrowhead matrix, for ``rig_emulator.arrowhead``.

Pure numerics, no I/O. ``F(lambda) = lambda - a - sum_j bc_j / (lambda - d_j)``: Newton on the
characteristic polynomial in product form (stopping once the root is verified), a slow root
polished on its offset from the nearest pole and verified, and the closed-form roots of the
deflated quadratic and cubic.
"""

from __future__ import annotations

import cmath
import math
from typing import Any

#: a root: float, or complex for an oscillatory pair
Num = Any
FAR_POLE = 1e300  # the pole of an absent spoke (its coupling is zero)


def polish3(
    a: float, q0: float, q1: float, q2: float, d0: float, d1: float, d2: float, lam: Num
) -> Num | None:
    """Newton on the characteristic polynomial p = F prod(x - d) (product form) from ``lam``,
    for three poles (two: ``q2 = 0``, ``d2`` far away).

    Stops as soon as F(lambda) is zero to rounding (1e-13 of its terms; a root of the deflated
    polynomial usually is at once); None if it is no root to 1e-9 after 12 steps, or hits a pole.
    """
    for _ in range(12):
        e0 = lam - d0
        e1 = lam - d1
        e2 = lam - d2
        if e0 == 0.0 or e1 == 0.0 or e2 == 0.0:
            return None
        t0 = q0 / e0
        t1 = q1 / e1
        t2 = q2 / e2
        f = lam - a - t0 - t1 - t2
        if abs(f) <= 1e-13 * (abs(lam) + abs(a) + abs(t0) + abs(t1) + abs(t2)):
            return lam
        den = 1.0 + t0 / e0 + t1 / e1 + t2 / e2 + f * (1.0 / e0 + 1.0 / e1 + 1.0 / e2)
        if den == 0.0:
            break
        lam -= f / den
    bc, d = (q0, q1, q2), (d0, d1, d2)
    return lam if _residual_ok(a, bc, [lam - q for q in d], lam) else None


def _residual_ok(a: float, bc: tuple[float, ...], diffs: list[Num], lam: Num) -> bool:
    """F(lambda) = 0 to rounding, with the differences lambda - d_j as given."""
    f = lam - a
    size = abs(lam) + abs(a)
    for q, dn in zip(bc, diffs, strict=True):
        if dn == 0.0:
            return False
        t = q / dn
        f -= t
        size += abs(t)
    return bool(abs(f) <= 1e-9 * size)


def anchored(
    a: float, bc: tuple[float, float, float], d: tuple[float, float, float], r: Num
) -> tuple[Num, tuple[Num, Num, Num] | None] | None:
    """A slow root polished and verified, with its differences lambda - d_k where they need care
    (None: plain ``lambda - d_k`` keeps its digits); None: not a root. Three poles (two: the
    third's ``bc`` zero and its pole far away).

    Near a pole (a spoke almost decoupled from the speed) lambda = d_j + delta with delta tiny:
    delta is solved for directly, delta G(delta) = b_j c_j, so c_j / (lambda - d_j) keeps its
    digits; elsewhere Newton on the characteristic polynomial.
    """
    g0, g1, g2 = abs(r - d[0]), abs(r - d[1]), abs(r - d[2])
    j = (0 if g0 <= g2 else 2) if g0 <= g1 else (1 if g1 <= g2 else 2)
    dj = d[j]
    if (g0, g1, g2)[j] <= 1e-3 * (abs(dj) + 1e-9):
        qj = bc[j]
        qa, qb = bc[j - 2], bc[j - 1]  # the other two, in cyclic order
        sa, sb = dj - d[j - 2], dj - d[j - 1]
        delta: Num = r - dj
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
        diffs = [delta, delta, delta]
        diffs[j], diffs[j - 2], diffs[j - 1] = delta, ea, eb
        if _residual_ok(a, bc, diffs, dj + delta):
            return dj + delta, (diffs[0], diffs[1], diffs[2])
    lam = polish3(a, bc[0], bc[1], bc[2], d[0], d[1], d[2], r)
    return None if lam is None else (lam, None)


def roots_quadratic(b1: float, b0: float) -> list[Num]:
    disc = b1 * b1 - 4.0 * b0
    if disc >= 0.0:
        r = -0.5 * (b1 + math.copysign(math.sqrt(disc), b1))
        return [r, b0 / r] if r != 0.0 else [0.0, -b1]
    s = cmath.sqrt(disc)
    return [0.5 * (-b1 + s), 0.5 * (-b1 - s)]


def roots_cubic(c2: float, c1: float, c0: float) -> list[Num]:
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
    return [x, *roots_quadratic(e1, c1 + x * e1)]


def roots(
    a: float, bc: tuple[float, float, float], d: tuple[float, float, float], three: bool
) -> tuple[float, list[Num]] | None:
    """The stiff root (Newton from two fixed-point steps of ``a``, verified) and the slow ones of
    the backward-deflated characteristic polynomial (not yet polished); None: no stiff root.
    ``three``: three poles, else two (``bc[2] = 0``, ``d[2]`` far away)."""
    q0, q1, q2 = bc
    d0, d1, d2 = d
    guess = a + q0 / (a - d0) + q1 / (a - d1) + q2 / (a - d2)
    guess = a + q0 / (guess - d0) + q1 / (guess - d1) + q2 / (guess - d2)
    lam = polish3(a, q0, q1, q2, d0, d1, d2, guess)
    if lam is None or isinstance(lam, complex) or not math.isfinite(lam) or lam == 0.0:
        return None
    if three:  # backward deflation (from the constant term: stable for the largest root)
        e2 = d0 * d1 + d0 * d2 + d1 * d2
        e3 = d0 * d1 * d2
        p1 = -e3 - a * e2 + q0 * (d1 + d2) + q1 * (d0 + d2) + q2 * (d0 + d1)
        p0 = a * e3 - q0 * d1 * d2 - q1 * d0 * d2 - q2 * d0 * d1
        k0 = -p0 / lam
        k1 = (k0 - p1) / lam
        k2 = (k1 - (e2 + a * (d0 + d1 + d2) - q0 - q1 - q2)) / lam
        return lam, roots_cubic(k2, k1, k0)
    k0 = (a * d0 * d1 - q0 * d1 - q1 * d0) / lam
    return lam, roots_quadratic((k0 - (d0 * d1 + a * (d0 + d1) - q0 - q1)) / lam, k0)
