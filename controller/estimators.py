"""Velocity estimators from the quantised encoder position: pure step functions.

The paper differentiates the position (section 5: "the speed was acquired by differential
algorithm"). With a 0.005 mm encoder at T = 80 ms one count is 0.0625 mm/s of velocity;
multiplied by a viscous estimate of 6e6 N/(mm/s) that is 375 kN per count: the thrust chatters.
Two better estimators are offered beside the paper's finite difference, selectable by name:

``finite-difference``
    v_k = (x_k - x_{k-1}) / T: the paper's. The average velocity over the last period.
``alpha-beta``
    the fixed-gain tracker x^- = x + v T, r = x_k - x^-, x += alpha r, v += beta r / T.
``kalman``
    a constant-velocity Kalman filter with white-noise acceleration (std ``acceleration_std``)
    and the quantisation noise of the encoder (variance q^2/12) as measurement noise.

Each estimator is a frozen parameter dataclass with ``initial_state(position)`` and
``step(state, position, dt) -> (state, velocity)``; states are frozen too.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from controller.api import check_nonnegative, check_positive
from protocol.errors import ConfigError


class VelocityEstimator(Protocol):
    """The interface every estimator implements."""

    name: str

    def initial_state(self, position_m: float) -> Any: ...

    def step(self, state: Any, position_m: float, dt_s: float) -> tuple[Any, float]: ...


# ---- finite difference ----------------------------------------------------------------------


@dataclass(frozen=True)
class FiniteDifferenceState:
    position_m: float


@dataclass(frozen=True)
class FiniteDifference:
    """The paper's backward difference (no parameters)."""

    name: str = "finite-difference"

    def initial_state(self, position_m: float) -> FiniteDifferenceState:
        return FiniteDifferenceState(position_m)

    def step(
        self, state: FiniteDifferenceState, position_m: float, dt_s: float
    ) -> tuple[FiniteDifferenceState, float]:
        velocity = (position_m - state.position_m) / dt_s if dt_s > 0.0 else 0.0
        return FiniteDifferenceState(position_m), velocity


# ---- alpha-beta -----------------------------------------------------------------------------


@dataclass(frozen=True)
class AlphaBetaState:
    position_m: float
    velocity_m_per_s: float


@dataclass(frozen=True)
class AlphaBeta:
    """Fixed-gain alpha-beta tracker; stable for 0 < alpha < 1, 0 < beta < 4 - 2 alpha."""

    alpha: float = 0.5
    beta: float = 0.1
    name: str = "alpha-beta"

    def __post_init__(self) -> None:
        check_positive("alpha", self.alpha)
        check_positive("beta", self.beta)
        if not (self.alpha < 1.0 and self.beta < 4.0 - 2.0 * self.alpha):
            raise ConfigError(
                f"alpha-beta gains alpha={self.alpha!r}, beta={self.beta!r} are outside the stable "
                "region 0 < alpha < 1, 0 < beta < 4 - 2*alpha"
            )

    def initial_state(self, position_m: float) -> AlphaBetaState:
        return AlphaBetaState(position_m, 0.0)

    def step(
        self, state: AlphaBetaState, position_m: float, dt_s: float
    ) -> tuple[AlphaBetaState, float]:
        if dt_s <= 0.0:
            return state, state.velocity_m_per_s
        predicted = state.position_m + state.velocity_m_per_s * dt_s
        residual = position_m - predicted
        x = predicted + self.alpha * residual
        v = state.velocity_m_per_s + self.beta * residual / dt_s
        return AlphaBetaState(x, v), v


# ---- Kalman ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class KalmanState:
    position_m: float
    velocity_m_per_s: float
    p11: float
    p12: float
    p22: float


@dataclass(frozen=True)
class Kalman:
    """Constant-velocity Kalman filter on the quantised position.

    :param acceleration_std_m_per_s2: std of the white acceleration noise per step (the model's
        trust in constant velocity; small = smooth but slow to follow a speed change).
    :param resolution_m: encoder quantum; the measurement variance is resolution^2 / 12.
    :param initial_velocity_std_m_per_s: prior std of the velocity at the first sample.
    """

    acceleration_std_m_per_s2: float = 1e-4
    resolution_m: float = 5e-6
    initial_velocity_std_m_per_s: float = 1e-3
    name: str = "kalman"

    def __post_init__(self) -> None:
        check_positive("acceleration_std_m_per_s2", self.acceleration_std_m_per_s2)
        check_positive("resolution_m", self.resolution_m)
        check_nonnegative("initial_velocity_std_m_per_s", self.initial_velocity_std_m_per_s)

    @property
    def measurement_variance_m2(self) -> float:
        return self.resolution_m**2 / 12.0

    def initial_state(self, position_m: float) -> KalmanState:
        return KalmanState(
            position_m,
            0.0,
            self.measurement_variance_m2,
            0.0,
            self.initial_velocity_std_m_per_s**2,
        )

    def step(self, state: KalmanState, position_m: float, dt_s: float) -> tuple[KalmanState, float]:
        if dt_s <= 0.0:
            return state, state.velocity_m_per_s
        # predict: x = F x, P = F P F' + Q with F = [[1, T], [0, 1]], Q from white acceleration
        t = dt_s
        x = state.position_m + state.velocity_m_per_s * t
        v = state.velocity_m_per_s
        q = self.acceleration_std_m_per_s2**2
        p11 = state.p11 + 2.0 * t * state.p12 + t * t * state.p22 + q * t**4 / 4.0
        p12 = state.p12 + t * state.p22 + q * t**3 / 2.0
        p22 = state.p22 + q * t * t
        # update with the position measurement
        s = p11 + self.measurement_variance_m2
        k1, k2 = p11 / s, p12 / s
        r = position_m - x
        x += k1 * r
        v += k2 * r
        n11 = (1.0 - k1) * p11
        n12 = (1.0 - k1) * p12
        n22 = p22 - k2 * p12
        return KalmanState(x, v, n11, n12, n22), v


ESTIMATORS: dict[str, type[FiniteDifference] | type[AlphaBeta] | type[Kalman]] = {
    "finite-difference": FiniteDifference,
    "alpha-beta": AlphaBeta,
    "kalman": Kalman,
}


def make_estimator(
    spec: Mapping[str, Any] | str | None, *, resolution_m: float = 5e-6
) -> FiniteDifference | AlphaBeta | Kalman:
    """An estimator from a name or a table ``{estimator = NAME, <its parameters>}``.

    ``None`` gives the paper's finite difference. The Kalman filter takes the encoder resolution
    of the controller config unless the table sets ``resolution_m``.

    :raises ConfigError: unknown estimator or parameter (the valid ones are named).
    """
    if spec is None:
        return FiniteDifference()
    table: dict[str, Any] = {"estimator": spec} if isinstance(spec, str) else dict(spec)
    name = table.pop("estimator", "finite-difference")
    if name not in ESTIMATORS:
        raise ConfigError(f"velocity estimator {name!r} is unknown; valid: {', '.join(ESTIMATORS)}")
    cls = ESTIMATORS[name]
    valid = {f for f in cls.__dataclass_fields__ if f != "name"}
    unknown = sorted(set(table) - valid)
    if unknown:
        raise ConfigError(
            f"velocity estimator {name!r} has no parameter {unknown[0]!r}; valid: "
            f"{', '.join(sorted(valid)) or '(none)'}"
        )
    if cls is Kalman:
        table.setdefault("resolution_m", resolution_m)
    return cls(**table)
