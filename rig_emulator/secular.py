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
_THIRD = 1.0 / 3.0


def polish(a: float, bc: tuple[float, ...], d: tuple[float, ...], lam: Num) -> Num | None:
    """Newton on the characteristic polynomial p = F prod(x - d) (product form) from ``lam``.

    Stops as soon as F(lambda) is zero to rounding (1e-13 of its terms; a root of the deflated
    polynomial usually is at once); None if it is no root to 1e-9 after 12 steps, or hits a pole.
    """
    for _ in range(12):
        f = lam - a
        df = 1.0
        inv = 0.0
        size = abs(lam) + abs(a)
        for q, dq in zip(bc, d, strict=True):
            dn = lam - dq
            if dn == 0.0:
                return None
            r = 1.0 / dn
            t = q * r
            f -= t
            df += t * r
            inv += r
            size += abs(t)
        if abs(f) <= 1e-13 * size:
            return lam
        den = df + f * inv
        if den == 0.0:
            break
        lam -= f / den
    return lam if _residual_ok(a, bc, [lam - q for q in d], lam) else None


def polish3(
    a: float, q0: float, q1: float, q2: float, d0: float, d1: float, d2: float, lam: Num
) -> Num | None:
    """:func:`polish` unrolled for three poles (two: ``q2 = 0``, ``d2`` far away)."""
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
    a: float, bc: tuple[float, ...], d: tuple[float, ...], r: Num
) -> tuple[Num, list[Num] | None] | None:
    """A slow root polished and verified, with its differences lambda - d_k where they need care
    (None: plain ``lambda - d_k`` keeps its digits); None: not a root.

    Near a pole (a spoke almost decoupled from the speed) lambda = d_j + delta with delta tiny:
    delta is solved for directly, delta G(delta) = b_j c_j, so c_j / (lambda - d_j) keeps its
    digits; elsewhere Newton on the characteristic polynomial.
    """
    n = len(d)
    j = 0
    near = abs(r - d[0])
    for i in range(1, n):
        gap = abs(r - d[i])
        if gap < near:
            j, near = i, gap
    dj = d[j]
    if near <= 1e-3 * (abs(dj) + 1e-9):
        delta: Num = r - dj
        for _ in range(8):
            g = dj + delta - a
            dg = 1.0
            for i in range(n):
                if i != j:
                    t = bc[i] / ((dj - d[i]) + delta)
                    g -= t
                    dg += t / ((dj - d[i]) + delta)
            dh = g + delta * dg
            if dh == 0.0:
                break
            step = (delta * g - bc[j]) / dh
            delta -= step
            if abs(step) <= 1e-14 * abs(delta):
                break
        diffs = [delta if i == j else (dj - d[i]) + delta for i in range(n)]
        if _residual_ok(a, bc, diffs, dj + delta):
            return dj + delta, diffs
    lam = polish(a, bc, d, r)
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
    q = 2.0 * c2**3 / 27.0 - c2 * c1 / 3.0 + c0
    disc = 0.25 * q * q + p**3 / 27.0
    if disc >= 0.0:
        s = math.sqrt(disc)
        u, w = -0.5 * q + s, -0.5 * q - s
        t = math.copysign(abs(u) ** _THIRD, u) + math.copysign(abs(w) ** _THIRD, w)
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
    return [x, *roots_quadratic(e1, c1 + x * e1)]
