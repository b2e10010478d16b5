"""Plant physics against hand computations: steady sliding, pre-sliding, reversal, stops, valves."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig_emulator import plant
from rig_emulator.params import RigParams, load_rig
from rig_emulator.plant import PlantState
from rig_emulator.sensors import sample

LAB = load_rig("lab")
MACHINE = load_rig("machine")
LOAD_N = 300e3


def hold(
    p: RigParams,
    s: PlantState,
    thrust_N: float,
    load_N: float,
    seconds: float,
    mask: int | None = None,
    **kw: float,
) -> PlantState:
    """Constant thrust force and load for ``seconds`` in 80 ms steps."""
    mask = p.all_groups_mask if mask is None else mask
    pressure = thrust_N / (p.piston_area_m2 * p.cylinders_in(mask))
    for _ in range(round(seconds / 0.08)):
        s = plant.advance(
            p,
            s,
            thrust_pressure_setpoint_Pa=pressure,
            load_force_N=load_N,
            group_mask=mask,
            dt_s=0.08,
            **kw,
        )
    return s


def steady_sliding_force(p: RigParams, v: float) -> float:
    """Hand formula: F_C + (F_S - F_C) exp(-(v/v_s)^2) + sigma2 v  (v > 0)."""
    return (
        p.coulomb_force_N
        + (p.stiction_force_N - p.coulomb_force_N)
        * math.exp(-((v / p.stribeck_velocity_m_per_s) ** 2))
        + p.sigma2_N_s_per_m * v
    )


@pytest.mark.parametrize(
    ("p", "load", "v"),
    [
        (LAB, LOAD_N, 1e-3),
        (LAB, LOAD_N, 0.33e-3),
        (MACHINE, 4e6, 1e-3),
        (MACHINE, 4e6, 0.4e-3),
    ],
)
def test_steady_sliding_speed_and_friction_match_the_hand_formula(
    p: RigParams, load: float, v: float
) -> None:
    friction = steady_sliding_force(p, v)
    s = hold(p, plant.initial_state(p, 0.2), load + friction, load, 16.0)  # machine: slow mode
    assert s.velocity_m_per_s == pytest.approx(v, rel=1e-9)
    assert plant.friction_force_N(p, s) == pytest.approx(friction, rel=1e-6)
    assert s.bristle_m == pytest.approx(plant.g_function_m(p, v), rel=1e-6)  # z = g(v) in sliding
    x1, t1 = s.position_m, s.t_s
    s = hold(p, s, load + friction, load, 2.0)
    assert s.position_m - x1 == pytest.approx(v * (s.t_s - t1), rel=1e-9)


@pytest.mark.parametrize("ratio", [0.2, 0.5, 0.9])
def test_below_break_away_only_pre_sliding(ratio: float) -> None:
    p = LAB
    s = hold(p, plant.initial_state(p, 0.2), LOAD_N, LOAD_N, 4.0)  # valves settle, balanced
    assert abs(s.velocity_m_per_s) < 1e-12 and abs(s.bristle_m) < 1e-12
    x1 = s.position_m
    pressure = lambda f: (LOAD_N + f) / p.piston_area_m2  # noqa: E731
    for i in range(100):  # ramp the net force slowly to ratio * F_S (v << v_s: quasi-static)
        f = ratio * p.stiction_force_N * (i + 1) / 100
        s = plant.advance(
            p,
            s,
            thrust_pressure_setpoint_Pa=pressure(f),
            load_force_N=LOAD_N,
            group_mask=1,
            dt_s=0.08,
        )
    s = hold(p, s, LOAD_N + ratio * p.stiction_force_N, LOAD_N, 4.0)
    # LuGre quasi-static pre-sliding: dz/dx = 1 - z/g0  ->  dx = -g0 ln(1 - F/F_S), g0 = F_S/sigma0
    g0 = p.stiction_force_N / p.sigma0_N_per_m
    expected = -g0 * math.log(1.0 - ratio)
    assert s.position_m - x1 == pytest.approx(expected, rel=0.01)
    assert s.bristle_m == pytest.approx(ratio * p.stiction_force_N / p.sigma0_N_per_m, rel=1e-6)
    if ratio == 0.2:  # small force: ~ F/sigma0
        assert s.position_m - x1 == pytest.approx(
            ratio * p.stiction_force_N / p.sigma0_N_per_m, rel=0.12
        )
    x2 = s.position_m
    s = hold(p, s, LOAD_N + ratio * p.stiction_force_N, LOAD_N, 5.0)
    assert abs(s.position_m - x2) < 1e-9  # it stays: no sliding below break-away
    assert abs(s.velocity_m_per_s) < 1e-9


def test_above_break_away_it_slides() -> None:
    p = LAB
    s = hold(p, plant.initial_state(p, 0.2), LOAD_N, LOAD_N, 4.0)
    x1 = s.position_m
    s = hold(p, s, LOAD_N + 1.02 * p.stiction_force_N, LOAD_N, 2.0)  # just above: creeps
    assert s.position_m - x1 > 40e-6
    assert s.velocity_m_per_s == pytest.approx(28.4e-6, rel=0.01)  # F_S*1.02 = steady f(28 um/s)
    s = hold(p, s, LOAD_N + 1.3 * p.stiction_force_N, LOAD_N, 2.0)
    assert s.velocity_m_per_s > 0.5e-3


def test_reversed_load_pushes_it_back() -> None:
    p = LAB
    v = 0.5e-3
    s = hold(p, plant.initial_state(p, 0.2), LOAD_N - steady_sliding_force(p, v), LOAD_N, 6.0)
    assert s.velocity_m_per_s == pytest.approx(-v, rel=1e-6)
    assert plant.friction_force_N(p, s) == pytest.approx(-steady_sliding_force(p, v), rel=1e-6)
    assert s.position_m < 0.2 - 2e-3


def test_end_stops_hold_and_release() -> None:
    p = LAB
    s = hold(p, plant.initial_state(p, p.stroke_max_m - 0.5e-3), LOAD_N + 100e3, LOAD_N, 3.0)
    assert s.position_m == p.stroke_max_m
    assert s.velocity_m_per_s == 0.0 and s.end_stop == 1
    r = sample(p, s)
    assert r.end_stop_extended and not r.end_stop_retracted
    s = hold(p, s, LOAD_N + 100e3, LOAD_N, 1.0)
    assert s.position_m == p.stroke_max_m  # still held
    s = hold(p, s, LOAD_N - 100e3, LOAD_N, 1.0)  # pull away
    assert s.position_m < p.stroke_max_m - 1e-3 and s.end_stop == 0
    s = hold(p, plant.initial_state(p, 0.5e-3), 0.0, LOAD_N, 3.0)  # pushed back onto the start
    assert s.position_m == p.stroke_min_m and s.end_stop == -1
    assert sample(p, s).end_stop_retracted


def test_retract_lock_holds_against_the_load() -> None:
    p = LAB
    s = hold(p, plant.initial_state(p, 0.2), LOAD_N + steady_sliding_force(p, 1e-3), LOAD_N, 3.0)
    lock = s.position_m
    s = hold(p, s, 0.0, LOAD_N, 3.0, retract_lock_m=lock)  # safe value 0 Pa, check valve closed
    assert s.position_m >= lock
    assert s.position_m - lock < 60e-6  # only the coasting of the stopping motion
    x1 = s.position_m
    s = hold(p, s, 0.0, LOAD_N, 3.0, retract_lock_m=lock)
    assert s.position_m == x1 and s.velocity_m_per_s == 0.0


def test_valve_is_a_first_order_lag_and_zero_turns_it_off() -> None:
    p = LAB
    s = plant.initial_state(p, 0.2)
    tau = p.thrust_valve_time_constant_s
    s1 = plant.advance(
        p, s, thrust_pressure_setpoint_Pa=10e6, load_force_N=0.0, group_mask=1, dt_s=tau
    )
    assert s1.thrust_pressure_Pa == pytest.approx(10e6 * (1 - math.exp(-1.0)), rel=1e-12)
    tl = p.load_valve_time_constant_s
    s2 = plant.advance(
        p, s, thrust_pressure_setpoint_Pa=0.0, load_force_N=100e3, group_mask=1, dt_s=tl
    )
    assert s2.load_pressure_Pa == pytest.approx(
        100e3 / p.load_area_m2 * (1 - math.exp(-1.0)), rel=1e-12
    )
    m = MACHINE
    assert m.thrust_valve_time_constant_s == 0.0
    s3 = plant.advance(
        m,
        plant.initial_state(m, 0.2),
        thrust_pressure_setpoint_Pa=10e6,
        load_force_N=4e6,
        group_mask=15,
        dt_s=1e-3,
    )
    assert s3.thrust_pressure_Pa == 10e6
    assert plant.load_force_N(m, s3) == pytest.approx(4e6)


def test_thrust_force_is_bounded_and_counts_the_driven_groups() -> None:
    m = MACHINE
    s = plant.initial_state(m, 0.2)
    s = plant.advance(
        m, s, thrust_pressure_setpoint_Pa=99e6, load_force_N=4e6, group_mask=0b0110, dt_s=1e-3
    )
    assert s.thrust_pressure_Pa == m.thrust_pressure_max_Pa  # Assumption 1: upper bound
    assert plant.thrust_force_N(m, s) == pytest.approx(
        m.thrust_pressure_max_Pa * m.piston_area_m2 * 8
    )
    s = plant.advance(
        m, s, thrust_pressure_setpoint_Pa=-5e6, load_force_N=4e6, group_mask=15, dt_s=1e-3
    )
    assert plant.thrust_force_N(m, s) == 0.0  # lower bound


def test_state_is_frozen_and_advance_is_pure() -> None:
    s = plant.initial_state(LAB, 0.2)
    with pytest.raises(AttributeError):
        s.position_m = 1.0  # type: ignore[misc]
    a = plant.advance(
        LAB, s, thrust_pressure_setpoint_Pa=15e6, load_force_N=LOAD_N, group_mask=1, dt_s=0.08
    )
    b = plant.advance(
        LAB, s, thrust_pressure_setpoint_Pa=15e6, load_force_N=LOAD_N, group_mask=1, dt_s=0.08
    )
    assert a == b and s.t_s == 0.0 and a.t_s == pytest.approx(0.08)


def test_start_outside_the_stroke_is_refused() -> None:
    from protocol.errors import ConfigError

    with pytest.raises(ConfigError, match="position_m"):
        plant.initial_state(LAB, 0.6)


@settings(max_examples=40, deadline=None)
@given(
    rig=st.sampled_from(["lab", "machine"]),
    steps=st.lists(
        st.tuples(
            st.floats(0.0, 40e6), st.floats(0.0, 2e7), st.integers(0, 15), st.floats(1e-4, 0.2)
        ),
        min_size=1,
        max_size=25,
    ),
    x0=st.floats(0.0, 1.0),
    lock=st.booleans(),
)
def test_any_command_sequence_stays_finite_and_inside_the_stroke(
    rig: str, steps: list[tuple[float, float, int, float]], x0: float, lock: bool
) -> None:
    p = LAB if rig == "lab" else MACHINE
    s = plant.initial_state(p, p.stroke_min_m + x0 * (p.stroke_max_m - p.stroke_min_m))
    for pressure, load, mask, dt in steps:
        mask &= p.all_groups_mask
        s = plant.advance(
            p,
            s,
            thrust_pressure_setpoint_Pa=pressure,
            load_force_N=load,
            group_mask=mask,
            dt_s=dt,
            retract_lock_m=s.position_m if lock else None,
        )
        assert math.isfinite(s.position_m + s.velocity_m_per_s + s.bristle_m)
        assert p.stroke_min_m <= s.position_m <= p.stroke_max_m
        assert 0.0 <= s.thrust_pressure_Pa <= p.thrust_pressure_max_Pa
        assert abs(s.bristle_m) <= p.stiction_force_N / p.sigma0_N_per_m * (1 + 1e-9)
