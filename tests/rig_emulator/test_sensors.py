"""Sensors: encoder quantisation (the DBC raw value is the count) and the pressure gauges."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol import codec
from rig_emulator import plant
from rig_emulator.params import load_rig
from rig_emulator.sensors import encoder_count, gauge_reading_Pa, sample

LAB = load_rig("lab")


@pytest.mark.parametrize(
    ("x_m", "count"),
    [
        (0.1995, 39900),
        (0.2, 40000),
        (0.0, 0),
        (0.2000024, 40000),
        (0.2000026, 40001),
        (0.1999976, 40000),
        (0.1999974, 39999),
        (-0.0000126, -3),
        (0.20498, 40996),
    ],
)
def test_known_positions_map_to_known_counts(x_m: float, count: int) -> None:
    assert encoder_count(LAB, x_m) == count


@given(st.floats(min_value=-0.5, max_value=0.5, allow_nan=False))
def test_quantised_position_is_a_multiple_within_half_a_count(x_m: float) -> None:
    n = encoder_count(LAB, x_m)
    assert abs(n * 5e-6 - x_m) <= 2.5e-6 + 1e-15


def test_feedback_raw_value_is_the_count() -> None:
    db = codec.load()
    s = plant.initial_state(LAB, 0.2073456)
    r = sample(LAB, s)
    assert r.encoder_count == 41469
    assert r.encoder_position_m(LAB) == pytest.approx(0.207345)
    data = db.encode(
        "RigFeedback",
        {
            "RigState": "Running",
            "Step": 1,
            "EncoderPosition": r.encoder_position_m(LAB) * 1e3,
            "EndStopRetracted": 0,
            "EndStopExtended": 0,
            "ThrustActive": 1,
        },
    )
    raw = db.message("RigFeedback").decode(data, scaling=False)["EncoderPosition"]
    assert raw == 41469
    value = db.decode(db.frame_id("RigFeedback"), data).signals["EncoderPosition"]
    assert value == pytest.approx(207.345, abs=1e-9)


def test_gauges_clip_to_0_40_mpa_and_round_to_1_kpa() -> None:
    assert gauge_reading_Pa(LAB, 12_345_678.0) == 12_346_000.0
    assert gauge_reading_Pa(LAB, -5.0) == 0.0
    assert gauge_reading_Pa(LAB, 55e6) == 40e6
    assert gauge_reading_Pa(LAB, 10e6, bias_Pa=0.5e6) == 10.5e6


def test_gauge_noise_is_seeded() -> None:
    import dataclasses

    noisy = dataclasses.replace(LAB, pressure_noise_std_Pa=0.05e6)
    a = [gauge_reading_Pa(noisy, 10e6, rng=np.random.default_rng(5)) for _ in range(3)]
    b = [gauge_reading_Pa(noisy, 10e6, rng=np.random.default_rng(5)) for _ in range(3)]
    assert a == b
    rng = np.random.default_rng(5)
    c = [gauge_reading_Pa(noisy, 10e6, rng=rng) for _ in range(200)]
    assert len(set(c)) > 20 and abs(np.mean(c) - 10e6) < 0.02e6
    assert gauge_reading_Pa(LAB, 10e6, rng=rng) == 10e6  # std 0: no noise
