"""The bench's own reference r(t): the position the operator's set-points ask for. Pure.

The bench judges the controller against this, never against what the controller reports
(docs/hil.md, "How the bench judges"). The operator sends, at every step k (t_k = k T), the
desired speed ``speed_at(t_k)`` and the start position x0; a speed change therefore takes effect
at the first step time at or after its ``at_s``. The reference is the C2 trajectory of these
set-points (the backstepping design needs x_1d twice differentiable):

- from t = 0: r = x0 + v0 t;
- at each change time t_c to speed v1, from the state (x_c, v_c, a_c) of r at t_c, the velocity
  blends to v1 over ``ramp_s`` (default 2 s) by the cubic Hermite profile
  v(s) = h00(s) v_c + h10(s) ramp_s a_c + h01(s) v1, s = (t - t_c) / ramp_s, and r is its exact
  integral; after the blend r grows at v1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

DEFAULT_RAMP_S = 2.0


@dataclass(frozen=True)
class _Segment:
    t0_s: float
    x0_mm: float
    v0_mm_per_s: float
    a0_mm_per_s2: float
    v1_mm_per_s: float
    ramp_s: float

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(position mm, speed mm/s, acceleration mm/s^2) at ``t_s`` >= t0."""
        dt = t_s - self.t0_s
        v0, a0, v1, tau = self.v0_mm_per_s, self.a0_mm_per_s2, self.v1_mm_per_s, self.ramp_s
        if tau <= 0.0 or dt >= tau:
            x_end = self.x0_mm + tau * (0.5 * v0 + tau * a0 / 12.0 + 0.5 * v1)
            return x_end + v1 * (dt - tau), v1, 0.0
        s = dt / tau
        s2, s3, s4 = s * s, s * s * s, s * s * s * s
        ta0 = tau * a0
        v = (2 * s3 - 3 * s2 + 1) * v0 + (s3 - 2 * s2 + s) * ta0 + (-2 * s3 + 3 * s2) * v1
        a = ((6 * s2 - 6 * s) * v0 + (3 * s2 - 4 * s + 1) * ta0 + (-6 * s2 + 6 * s) * v1) / tau
        x = self.x0_mm + tau * (
            (s4 / 2 - s3 + s) * v0 + (s4 / 4 - 2 * s3 / 3 + s2 / 2) * ta0 + (-s4 / 2 + s3) * v1
        )
        return x, v, a


class Reference:
    """r(t) of one scenario (see the module docstring).

    :param start_mm: x0, the desired position at t = 0.
    :param speeds: (at_s, mm_per_s) pairs, the first at 0.
    :param period_s: the step period T (changes take effect on the step grid).
    :param ramp_s: duration of the blend of a speed change.
    """

    def __init__(
        self,
        start_mm: float,
        speeds: Sequence[tuple[float, float]],
        period_s: float,
        ramp_s: float = DEFAULT_RAMP_S,
    ) -> None:
        first = _Segment(0.0, start_mm, speeds[0][1], 0.0, speeds[0][1], 0.0)
        self._segments = [first]
        for at_s, v1 in speeds[1:]:
            t_c = math.ceil(at_s / period_s - 1e-9) * period_s  # the first step at/after at_s
            last = self._segments[-1]
            if v1 == last.v1_mm_per_s:
                continue
            if t_c <= last.t0_s and len(self._segments) > 1:  # two changes in one step
                self._segments.pop()
                last = self._segments[-1]
                if v1 == last.v1_mm_per_s:
                    continue
            x, v, a = last.at(t_c)
            self._segments.append(_Segment(t_c, x, v, a, v1, ramp_s))

    def mm(self, t_s: float) -> float:
        """r(t_s) in mm."""
        seg = self._segments[0]
        for candidate in self._segments:
            if candidate.t0_s <= t_s + 1e-12:
                seg = candidate
        return seg.at(max(t_s, seg.t0_s))[0]
