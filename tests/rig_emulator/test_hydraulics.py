"""The compressible plant against theory: the oil spring, the filling chamber, the relief valve's
steady state, hysteresis, flow saturation and the stick-slip boundary."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import ConfigError
from rig_emulator import hydraulics as hy
from rig_emulator.params import RigParams, load_rig, parse_rig
from rig_emulator.plant import PlantState, advance, initial_state

LAB = load_rig("lab-hydraulic")


def _with(p: RigParams, **hydraulics: float) -> RigParams:
    changed = dataclasses.replace(p.hydraulics, **hydraulics)  # type: ignore[arg-type]
    return dataclasses.replace(p, hydraulics=changed)


def _frictionless(p: RigParams) -> RigParams:
    return dataclasses.replace(
        p,
        sigma0_N_per_m=1.0,
        sigma1_N_s_per_m=0.0,
        sigma2_N_s_per_m=0.0,
        coulomb_force_N=1e-3,
        stiction_force_N=1e-3,
    )


def _run(
    p: RigParams, state: PlantState, setpoint_Pa: float, load_N: float, dt_s: float, n: int
) -> list[PlantState]:
    out = [state]
    for _ in range(n):
        state = advance(
            p,
            state,
            thrust_pressure_setpoint_Pa=setpoint_Pa,
            load_force_N=load_N,
            group_mask=1,
            dt_s=dt_s,
        )
        out.append(state)
    return out


def test_blocked_cylinder_oscillates_at_the_hydraulic_natural_frequency() -> None:
    """No flow in or out of either chamber: the mass on two oil springs, omega_h = sqrt(k/m)."""
    p = _with(
        _frictionless(LAB),
        thrust_supply_flow_m3_per_s=1e-7,
        load_supply_flow_m3_per_s=0.0,
        leakage_m3_per_s_per_Pa=0.0,
        thrust_relief_conductance_m3_per_s_per_Pa=1e-14,
        load_relief_conductance_m3_per_s_per_Pa=1e-14,
    )
    x0, pt0 = 0.2, 10e6
    a_t, a_l = p.piston_area_m2, p.load_area_m2
    h = p.hydraulics
    c_t = hy.thrust_capacitance_m3_per_Pa(h, a_t, 1, x0 - p.stroke_min_m)
    c_l = hy.load_capacitance_m3_per_Pa(h, a_l, p.stroke_max_m - x0)
    omega_theory = math.sqrt((a_t**2 / c_t + a_l**2 / c_l) / p.mass_kg)
    # the same through beta_eff = V / C per chamber: sqrt(beta A^2 / (V m)) summed over chambers
    v_t = a_t * x0 + h.thrust_hose_volume_m3
    beta_t = hy.effective_bulk_modulus_Pa(h, v_t, h.thrust_hose_volume_m3)
    assert beta_t * a_t**2 / v_t == pytest.approx(a_t**2 / c_t, rel=1e-12)
    state = PlantState(
        0.0, x0, 1e-3, 0.0, pt0, pt0 * a_t / a_l, valves=hy.ValveState(31e6, 31e6, 31.5e6, 31.5e6)
    )
    dt = 2e-4
    states = _run(p, state, 31.5e6, 31.5e6 * a_l, dt, 400)
    v = np.array([s.velocity_m_per_s for s in states])
    t = np.array([s.t_s for s in states])
    up = np.nonzero((v[:-1] < 0) & (v[1:] >= 0))[0]
    crossings = t[up] - v[up] * dt / (v[up + 1] - v[up])  # linear interpolation
    period = float(np.mean(np.diff(crossings)))
    omega = 2 * math.pi / period
    print(f"omega_h theory {omega_theory:.2f} rad/s, measured {omega:.2f} rad/s")
    assert len(crossings) >= 5
    assert omega == pytest.approx(omega_theory, rel=2e-3)
    # chamber pressures swing in anti-phase around their start, the thrust one by A v0 / (C omega)
    pt = np.array([s.thrust_pressure_Pa for s in states])
    assert (pt.max() - pt0) == pytest.approx(a_t * 1e-3 / (c_t * omega_theory), rel=0.05)


def test_closed_chamber_rises_at_flow_over_capacitance_then_settles_at_the_setpoint() -> None:
    p = _with(LAB, load_supply_flow_m3_per_s=0.0, thrust_relief_hysteresis_Pa=0.0)
    x_end = p.stroke_max_m
    state = dataclasses.replace(initial_state(p, x_end), end_stop=1)
    h = p.hydraulics
    q, _ = hy.supply_flows_m3_per_s(h, 1)
    cap = hy.thrust_capacitance_m3_per_Pa(h, p.piston_area_m2, 1, x_end - p.stroke_min_m)
    dt = 2e-3
    setpoint = 20e6
    states = _run(p, state, setpoint, 0.0, dt, 1500)
    pt = np.array([s.thrust_pressure_Pa for s in states])
    t = np.array([s.t_s for s in states])
    assert all(s.end_stop == 1 for s in states[1:])  # blocked: held against the stroke end
    target = 10e6  # far below cracking: the relief passes next to nothing
    i = int(np.argmax(pt >= target))
    t_cross = t[i - 1] + (target - pt[i - 1]) * dt / (pt[i] - pt[i - 1])
    t_theory = (
        -cap / h.leakage_m3_per_s_per_Pa * math.log(1 - h.leakage_m3_per_s_per_Pa * target / q)
    )
    print(f"10 MPa after {t_cross * 1e3:.1f} ms, theory C p / Q = {t_theory * 1e3:.1f} ms")
    assert t_cross == pytest.approx(t_theory, rel=2e-3)
    # the calibrated relief valve holds a blocked chamber exactly at the set-point
    assert pt[-1] == pytest.approx(setpoint, rel=1e-9)
    assert pt.max() <= setpoint * 1.001  # no overshoot on a blocked, flow-limited fill


def test_steady_state_equals_the_ideal_plants() -> None:
    """Blocked: the same pressures as the ideal plant. Sliding: the same mechanical balance, the
    chamber pressure below the set-point by the flow the cylinder takes from the relief."""
    p = _with(LAB, thrust_relief_hysteresis_Pa=0.0, load_relief_hysteresis_Pa=0.0)
    ideal = load_rig("lab")
    load_n = 300e3
    for rig in (p, ideal):  # held at the stroke end: pressures are the set-points
        s = dataclasses.replace(initial_state(rig, rig.stroke_max_m), end_stop=1)
        s = _run(rig, s, 25e6, load_n, 0.08, 100)[-1]
        assert s.thrust_pressure_Pa == pytest.approx(25e6, rel=1e-9)
        assert s.load_pressure_Pa == pytest.approx(load_n / rig.load_area_m2, rel=1e-9)
    setpoint = (load_n + ideal.steady_friction_N(0.5e-3)) / ideal.piston_area_m2
    ends = []
    for rig in (p, ideal):
        states = _run(rig, initial_state(rig, 0.1), setpoint, load_n, 0.08, 300)
        ends.append(states[-1])
    comp, ide = ends
    assert ide.velocity_m_per_s == pytest.approx(0.5e-3, rel=1e-6)
    a = p.piston_area_m2
    balance = a * comp.thrust_pressure_Pa - p.load_area_m2 * comp.load_pressure_Pa
    assert balance == pytest.approx(p.steady_friction_N(comp.velocity_m_per_s), rel=1e-6)
    g = p.hydraulics.thrust_relief_conductance_m3_per_s_per_Pa
    drop = a * comp.velocity_m_per_s / g  # the relief passes A v less
    assert setpoint - comp.thrust_pressure_Pa == pytest.approx(drop, rel=0.05)
    assert comp.velocity_m_per_s == pytest.approx(ide.velocity_m_per_s, rel=0.35)


def test_hysteresis_leaves_the_setting_half_a_band_short_from_either_side() -> None:
    p = LAB
    band = p.hydraulics.thrust_relief_hysteresis_Pa
    s = dataclasses.replace(initial_state(p, p.stroke_max_m), end_stop=1)
    s = _run(p, s, 10e6, 0.0, 0.08, 5)[-1]
    up = _run(p, s, 20e6, 0.0, 0.08, 200)[-1]
    assert up.thrust_pressure_Pa == pytest.approx(20e6 - band / 2, rel=1e-6)
    again = _run(p, up, 20e6 - 0.4 * band, 0.0, 0.08, 50)[-1]  # back inside the play: no change
    assert again.thrust_pressure_Pa == pytest.approx(up.thrust_pressure_Pa, rel=1e-9)
    down = _run(p, again, 15e6, 0.0, 0.08, 200)[-1]
    assert down.thrust_pressure_Pa == pytest.approx(15e6 + band / 2, rel=1e-6)


def test_pump_flow_limits_the_speed() -> None:
    """Full thrust against no load: the cylinder cannot outrun supply flow / area."""
    p = _with(LAB, thrust_supply_flow_m3_per_s=1e-4)
    states = _run(p, initial_state(p, 0.05), 31.5e6, 0.0, 0.08, 60)
    v_max = 1e-4 / p.piston_area_m2
    v = states[-1].velocity_m_per_s
    assert v < v_max and v > 0.9 * v_max
    ideal = load_rig("lab")
    v_ideal = _run(ideal, initial_state(ideal, 0.05), 31.5e6, 0.0, 0.08, 60)[-1].velocity_m_per_s
    assert v_ideal > 3 * v_max  # the ideal force source knows no flow limit


SOFT = {"thrust_hose_volume_m3": 10e-3, "load_hose_volume_m3": 10e-3, "hose_bulk_modulus_Pa": 0.1e9}


def _flow_driven(sigma2: float, speed_m_per_s: float, soft: bool) -> np.ndarray:
    """Velocities (second half of 120 s) of the lab rig pushed by a constant flow A v through the
    oil (relief shut), from just below break-away; ``soft``: long, air-laden hoses."""
    p = dataclasses.replace(LAB, sigma2_N_s_per_m=sigma2)
    p = _with(
        p,
        thrust_supply_flow_m3_per_s=speed_m_per_s * p.piston_area_m2,
        load_supply_flow_m3_per_s=0.0,
        leakage_m3_per_s_per_Pa=0.0,
        **(SOFT if soft else {}),
    )
    load_n = 300e3
    pt0 = (load_n + 0.95 * p.coulomb_force_N) / p.piston_area_m2
    s = dataclasses.replace(
        initial_state(p, 0.2), thrust_pressure_Pa=pt0, load_pressure_Pa=load_n / p.load_area_m2
    )
    states = _run(p, s, 31.5e6, load_n, 0.05, 2400)
    return np.array([st.velocity_m_per_s for st in states[1200:]])


def stribeck_slope_N_s_per_m(p: RigParams, v: float) -> float:
    """-(d/dv) of the Stribeck part of the steady friction at ``v`` > 0."""
    r = v / p.stribeck_velocity_m_per_s
    return (
        2
        * (p.stiction_force_N - p.coulomb_force_N)
        * r
        / p.stribeck_velocity_m_per_s
        * math.exp(-r * r)
    )


def drive_stiffness_N_per_m(p: RigParams, x: float) -> float:
    """The oil columns' spring on the piston, A_t^2 / C_t + A_l^2 / C_l."""
    h = p.hydraulics
    c_t = hy.thrust_capacitance_m3_per_Pa(h, p.piston_area_m2, 1, x - p.stroke_min_m)
    c_l = hy.load_capacitance_m3_per_Pa(h, p.load_area_m2, p.stroke_max_m - x)
    return p.piston_area_m2**2 / c_t + p.load_area_m2**2 / c_l


@pytest.mark.parametrize(
    ("sigma2", "soft", "sticks"),
    [
        (0.5e7, True, True),
        (2.2e7, True, False),
        (LAB.sigma2_N_s_per_m, True, False),
        (0.5e7, False, False),
    ],
)
def test_stick_slip_at_low_speed_when_friction_falls_and_the_oil_is_soft(
    sigma2: float, soft: bool, sticks: bool
) -> None:
    """At 0.05 mm/s: stick-slip needs sigma2 below the Stribeck fall (1.6e7 N s/m here) *and* an
    oil spring k below k_crit = (fall - sigma2) v / L, L = F_C / sigma0 (docs/rig.md)."""
    speed = 0.05e-3
    fall = stribeck_slope_N_s_per_m(LAB, speed)
    assert fall == pytest.approx(1.6e7, rel=0.02)
    p = _with(LAB, **SOFT) if soft else LAB
    k = drive_stiffness_N_per_m(p, 0.2)
    k_crit = (fall - sigma2) * speed * LAB.sigma0_N_per_m / LAB.coulomb_force_N
    assert (k < k_crit) is sticks  # the documented boundary predicts each case
    v = _flow_driven(sigma2, speed, soft)
    if sticks:
        assert v.min() < 0.1 * speed and v.max() > 2 * speed
    else:
        assert v.min() > 0.5 * speed and v.max() < 2 * speed


def test_hydraulics_section_is_validated() -> None:
    from rig_emulator.params import RIGS_DIR

    text = (RIGS_DIR / "lab-hydraulic.toml").read_text()
    with pytest.raises(ConfigError, match=r"hydraulics\.model: 'stiff' is not one of"):
        parse_rig(text.replace('model = "compressible"', 'model = "stiff"'))
    with pytest.raises(ConfigError, match=r"unknown key hydraulics\.bulk_Pa"):
        parse_rig(text.replace("oil_bulk_modulus_Pa", "bulk_Pa"))
    with pytest.raises(ConfigError, match=r"oil_bulk_modulus_Pa: -1.0 is outside"):
        parse_rig(text.replace("oil_bulk_modulus_Pa = 1.6e9", "oil_bulk_modulus_Pa = -1.0"))
    assert load_rig("lab").hydraulics == hy.IDEAL
    assert load_rig("machine-hydraulic").hydraulics.load_circuit == "direct"


@settings(max_examples=15, deadline=None)
@given(
    rig=st.sampled_from(["lab-hydraulic", "machine-hydraulic"]),
    steps=st.lists(
        st.tuples(
            st.floats(0.0, 40e6), st.floats(0.0, 2e7), st.integers(1, 15), st.floats(1e-4, 0.2)
        ),
        min_size=1,
        max_size=12,
    ),
    x0=st.floats(0.0, 1.0),
    lock=st.booleans(),
)
def test_any_command_sequence_stays_finite_and_inside_the_stroke(
    rig: str, steps: list[tuple[float, float, int, float]], x0: float, lock: bool
) -> None:
    p = load_rig(rig)
    s = initial_state(p, p.stroke_min_m + x0 * (p.stroke_max_m - p.stroke_min_m))
    for pressure, load, mask, dt in steps:
        mask &= p.all_groups_mask
        s = advance(
            p,
            s,
            thrust_pressure_setpoint_Pa=pressure,
            load_force_N=load,
            group_mask=mask or 1,
            dt_s=dt,
            retract_lock_m=s.position_m if lock else None,
        )
        values = (
            s.position_m,
            s.velocity_m_per_s,
            s.bristle_m,
            s.thrust_pressure_Pa,
            s.load_pressure_Pa,
        )
        assert all(math.isfinite(v) for v in values)
        assert p.stroke_min_m <= s.position_m <= p.stroke_max_m
        assert -1e5 < s.thrust_pressure_Pa < 45e6
