"""The desired trajectory x_1d(t) from the operator's set-points: pure, closed-form, C2.

The backstepping design needs x_1d twice differentiable (section 3.1, step 1). The operator sends a
start position (x_1d at the start of the run) and a desired speed "from this step on". The first
speed holds from t0; a later speed change is blended over ``speed_ramp_s`` by a velocity profile
from the current (v, a) to (v_new, 0): a cubic Hermite plus the bump c s^2 (1 - s)^2 (s = time
into the ramp / ramp), whose c makes the smoothed position meet the operator's unsmoothed,
piecewise-linear reference (the bench's r(t)) at the end of the ramp. So x_1d, v_d and a_d stay
continuous, even when a new set-point arrives in the middle of a ramp, and after every ramp x_1d
is the bench's reference again, with no lasting offset (a plain Hermite blend would leave
ramp * (v0 - v1) / 2 behind: 0.5 mm in sim1). Position is integrated in closed form: no drift.
"""

from __future__ import annotations

from dataclasses import dataclass

from controller.api import Reference, check_finite, check_nonnegative


@dataclass(frozen=True)
class TrajectoryParams:
    """:param speed_ramp_s: duration of the blend of a speed change (0: a step in speed)."""

    speed_ramp_s: float = 2.0

    def __post_init__(self) -> None:
        check_nonnegative("speed_ramp_s", self.speed_ramp_s)


@dataclass(frozen=True)
class TrajectoryState:
    """One segment: from (t0, x0, v0, a0) the velocity blends to v1 over ramp_s, then holds.

    ``bump_m_per_s`` is c of the catch-up term; ``xu0_m`` the operator's unsmoothed position at t0.
    """

    t0_s: float
    x0_m: float
    v0_m_per_s: float
    a0_m_per_s2: float
    v1_m_per_s: float
    ramp_s: float
    bump_m_per_s: float = 0.0
    xu0_m: float | None = None

    def unsmoothed_m(self, t_s: float) -> float:
        """The operator's piecewise-linear reference at ``t_s`` >= t0 (speed v1 from t0)."""
        xu0 = self.x0_m if self.xu0_m is None else self.xu0_m
        return xu0 + self.v1_m_per_s * (t_s - self.t0_s)


def start(t_s: float, start_position_m: float, speed_m_per_s: float) -> TrajectoryState:
    """The trajectory of a run starting at ``t_s`` from ``start_position_m`` at constant speed."""
    x0 = check_finite("start_position_m", start_position_m)
    v = check_finite("speed_m_per_s", speed_m_per_s)
    return TrajectoryState(check_finite("t_s", t_s), x0, v, 0.0, v, 0.0, 0.0, x0)


def evaluate(state: TrajectoryState, t_s: float) -> Reference:
    """x_1d, its speed and acceleration at ``t_s`` (before t0: extrapolated from (v0, a0))."""
    dt = t_s - state.t0_s
    v0, a0, v1, tau = state.v0_m_per_s, state.a0_m_per_s2, state.v1_m_per_s, state.ramp_s
    if dt <= 0.0:
        return Reference(state.x0_m + v0 * dt + 0.5 * a0 * dt * dt, v0 + a0 * dt, a0)
    c = state.bump_m_per_s
    if tau <= 0.0 or dt >= tau:
        x_end = state.x0_m + tau * (0.5 * v0 + tau * a0 / 12.0 + 0.5 * v1 + c / 30.0)
        return Reference(x_end + v1 * (dt - tau), v1, 0.0)
    s = dt / tau
    s2, s3, s4, s5 = s * s, s * s * s, s**4, s**5
    h00, h10, h01 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2
    d00, d10, d01 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s
    i00, i10, i01 = s4 / 2 - s3 + s, s4 / 4 - 2 * s3 / 3 + s2 / 2, -s4 / 2 + s3
    bump, d_bump, i_bump = s2 - 2 * s3 + s4, 2 * s - 6 * s2 + 4 * s3, s3 / 3 - s4 / 2 + s5 / 5
    ta0 = tau * a0
    v = h00 * v0 + h10 * ta0 + h01 * v1 + c * bump
    a = (d00 * v0 + d10 * ta0 + d01 * v1 + c * d_bump) / tau
    x = state.x0_m + tau * (i00 * v0 + i10 * ta0 + i01 * v1 + c * i_bump)
    return Reference(x, v, a)


def change_speed(
    params: TrajectoryParams, state: TrajectoryState, t_s: float, speed_m_per_s: float
) -> TrajectoryState:
    """The trajectory after the operator asks for ``speed_m_per_s`` at ``t_s`` (smoothed)."""
    v_new = check_finite("speed_m_per_s", speed_m_per_s)
    if v_new == state.v1_m_per_s:
        return state
    now = evaluate(state, t_s)
    xu_now = state.unsmoothed_m(t_s)
    tau = params.speed_ramp_s
    if tau <= 0.0:
        return TrajectoryState(t_s, now.x_d_m, v_new, 0.0, v_new, 0.0, 0.0, xu_now)
    # the smoothed x at the end of the ramp must equal the unsmoothed xu_now + v_new tau
    hermite_mean = 0.5 * now.v_d_m_per_s + tau * now.a_d_m_per_s2 / 12.0 + 0.5 * v_new
    c = 30.0 * ((xu_now - now.x_d_m) / tau + v_new - hermite_mean)
    return TrajectoryState(t_s, now.x_d_m, now.v_d_m_per_s, now.a_d_m_per_s2, v_new, tau, c, xu_now)
