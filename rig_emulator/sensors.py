"""The rig's sensors, sampled at each BenchSync: encoder, thrust and load gauges, end stops.

Pure: the only state is the caller's ``numpy.random.Generator`` for the optional gauge noise.

- Encoder: quantised to whole counts of ``encoder_resolution_m`` (0.005 mm) by rounding to the
  *nearest* count (an interpolating encoder: error within +-res/2, zero mean; floor would bias the
  position by -res/2 and flip at exact multiples through floating-point error). The DBC raw value
  of ``RigFeedback.EncoderPosition`` is this count.
- Gauges: 0..``pressure_gauge_max_Pa`` (40 MPa), reading = true pressure (+ bias) (+ seeded
  Gaussian noise of ``pressure_noise_std_Pa``), clipped to the gauge range, rounded to
  ``pressure_gauge_resolution_Pa`` (the DBC's 0.001 MPa).
- End-stop switches: on when the plant is held at the stroke start / end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig_emulator.params import RigParams
from rig_emulator.plant import PlantState


@dataclass(frozen=True)
class Readings:
    """What the rig's sensors report at one sample (SI, plus the raw encoder count)."""

    encoder_count: int
    thrust_pressure_Pa: float
    load_pressure_Pa: float
    end_stop_retracted: bool
    end_stop_extended: bool

    def encoder_position_m(self, params: RigParams) -> float:
        """The quantised position, an exact multiple of the encoder resolution."""
        return self.encoder_count * params.encoder_resolution_m


def encoder_count(params: RigParams, position_m: float) -> int:
    """Nearest whole encoder count of ``position_m`` (round half up)."""
    return math.floor(position_m / params.encoder_resolution_m + 0.5)


def gauge_reading_Pa(
    params: RigParams,
    pressure_Pa: float,
    *,
    bias_Pa: float = 0.0,
    rng: np.random.Generator | None = None,
) -> float:
    """A pressure gauge's reading of ``pressure_Pa``: bias, noise, range clip, resolution."""
    value = pressure_Pa + bias_Pa
    if rng is not None and params.pressure_noise_std_Pa > 0.0:
        value += float(rng.normal(0.0, params.pressure_noise_std_Pa))
    value = min(max(value, 0.0), params.pressure_gauge_max_Pa)
    res = params.pressure_gauge_resolution_Pa
    return min(math.floor(value / res + 0.5) * res, params.pressure_gauge_max_Pa)


def sample(
    params: RigParams,
    state: PlantState,
    *,
    rng: np.random.Generator | None = None,
    position_m: float | None = None,
    thrust_bias_Pa: float = 0.0,
    load_bias_Pa: float = 0.0,
) -> Readings:
    """Sample every sensor of the rig in ``state``.

    :param position_m: the position the encoder sees (a fault may differ from the plant's);
        default: the plant's.
    :param thrust_bias_Pa: offset of the thrust gauge (fault injection); likewise ``load_bias_Pa``.
    """
    x = state.position_m if position_m is None else position_m
    tol = 0.5 * params.encoder_resolution_m
    return Readings(
        encoder_count=encoder_count(params, x),
        thrust_pressure_Pa=gauge_reading_Pa(
            params, state.thrust_pressure_Pa, bias_Pa=thrust_bias_Pa, rng=rng
        ),
        load_pressure_Pa=gauge_reading_Pa(
            params, state.load_pressure_Pa, bias_Pa=load_bias_Pa, rng=rng
        ),
        end_stop_retracted=state.position_m <= params.stroke_min_m + tol,
        end_stop_extended=state.position_m >= params.stroke_max_m - tol,
    )
