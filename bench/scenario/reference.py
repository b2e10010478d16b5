"""The bench's own reference r(t): the position the operator's set-points ask for. Pure.

The bench judges the controller against this, never against what the controller reports
(docs/hil.md, "How the bench judges"). The operator sends, at every step k (t_k = k T), the desired
speed of the scenario at t_k and the start position x0; a speed change ``at_s`` therefore takes
effect at the first step time t_c >= ``at_s``. r is the integral of that speed:

    r(t) = x0 + sum over the speed segments [t_i, t_(i+1)) before t of v_i (min(t, t_(i+1)) - t_i)

piecewise linear, unsmoothed. A controller may smooth a change (the backstepping design needs a
C2 trajectory); how far its own trajectory strays from r is reported, never judged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class Reference:
    """r(t) of one scenario (see the module docstring).

    :param start_mm: x0, the desired position at t = 0.
    :param speeds: (at_s, mm_per_s) pairs, the first at 0.
    :param period_s: the step period T (changes take effect on the step grid).
    """

    def __init__(
        self, start_mm: float, speeds: Sequence[tuple[float, float]], period_s: float
    ) -> None:
        self._segments: list[tuple[float, float, float]] = []  # (t_i, r(t_i), v_i)
        x, t_prev, v_prev = float(start_mm), 0.0, float(speeds[0][1])
        self._segments.append((0.0, x, v_prev))
        for at_s, v in speeds[1:]:
            t_c = math.ceil(at_s / period_s - 1e-9) * period_s  # the first step at/after at_s
            x += v_prev * (t_c - t_prev)
            if self._segments[-1][0] >= t_c:  # two changes in one step: the later one wins
                self._segments.pop()
            self._segments.append((t_c, x, float(v)))
            t_prev, v_prev = t_c, float(v)

    def mm(self, t_s: float) -> float:
        """r(t_s) in mm."""
        t_i, x_i, v_i = self._segments[0]
        for segment in self._segments:
            if segment[0] <= t_s + 1e-12:
                t_i, x_i, v_i = segment
        return x_i + v_i * (t_s - t_i)
