"""The integrator's accuracy claim: position within 1 um of scipy Radau (rtol 1e-10).

The lab scenario (rig_emulator.reference.scenario_lab_60s) is a whole 60 s experiment: start from
rest below break-away, sliding with a controller-like command ripple every step, stick-slip around
the break-away force, a +100 kN load step at 30 s, a reversal and a stop. The Radau reference
restarts at every 80 ms command change, with an analytic Jacobian.
"""

from __future__ import annotations

import cmath
import dataclasses
import math

import numpy as np
import pytest

from rig_emulator.integrator import phis
from rig_emulator.params import load_rig
from rig_emulator.reference import Command, run_plant, run_radau, scenario_lab_60s

PERIOD_S = 0.08
TOLERANCE_M = 1e-6  # the claim: 1 um over a whole experiment


def _compare(p, commands, x0):  # type: ignore[no-untyped-def]
    ours = run_plant(p, commands, PERIOD_S, x0)
    ref = run_radau(p, commands, PERIOD_S, x0, rtol=1e-10)
    return ours, ref, float(np.max(np.abs(ours[:, 1] - ref[:, 1])))


def test_lab_60_s_experiment_within_1_um_of_radau() -> None:
    p = load_rig("lab")
    commands = scenario_lab_60s(p, PERIOD_S)
    ours, ref, err = _compare(p, commands, 0.1995)
    assert len(commands) == 750
    # the scenario really covers the regimes it claims
    v = ref[:, 2]
    assert np.any(np.abs(v[:30]) < 1e-6)  # rest / pre-sliding at the start
    assert v.max() > 0.9e-3 and v.min() < -0.4e-3  # sliding both ways
    stick_slip = v[(ref[:, 0] > 18.0) & (ref[:, 0] < 30.0)]
    assert np.any(np.abs(stick_slip) < 1e-5) and np.any(stick_slip > 0.3e-3)
    print(f"lab 60 s: max |x - x_Radau| = {err * 1e9:.2f} nm")
    assert err < TOLERANCE_M
    assert np.max(np.abs(ours[:, 3] - ref[:, 3])) < 0.1 * TOLERANCE_M  # bristle too


def test_machine_within_1_um_of_radau_with_an_earth_pressure_step() -> None:
    p = load_rig("machine")
    rng = np.random.default_rng(3)
    area = p.piston_area_m2 * p.cylinder_count
    commands = []
    for k in range(100):  # 8 s: break-away, sliding at ~1 mm/s with ripple, F 4 -> 5 MN at 4 s
        t = k * PERIOD_S
        load = 4e6 if t < 4.0 else 5e6
        force = load + (0.9 * p.stiction_force_N * t / 1.5 if t < 1.5
                        else p.steady_friction_N(1e-3) + 2e5 * rng.standard_normal())
        commands.append(Command(force / area, load, p.all_groups_mask))
    _ours, _ref, err = _compare(p, commands, 0.1)
    print(f"machine 8 s: max |x - x_Radau| = {err * 1e9:.2f} nm")
    assert err < TOLERANCE_M


def test_underdamped_parameters_use_the_complex_branch_and_stay_accurate() -> None:
    p = dataclasses.replace(load_rig("lab"), sigma1_N_s_per_m=1e4, sigma2_N_s_per_m=2e6,
                            thrust_valve_time_constant_s=0.0)
    c = (p.sigma1_N_s_per_m + p.sigma2_N_s_per_m) / p.mass_kg
    assert (c / 2) ** 2 < p.sigma0_N_per_m / p.mass_kg  # complex eigenvalues at rest
    area = p.piston_area_m2
    nets = [30e3] * 5 + [62e3] * 10 + [50e3] * 10 + [-50e3] * 10
    commands = [Command((300e3 + f) / area, 300e3, 1) for f in nets]
    _ours, _ref, err = _compare(p, commands, 0.2)
    assert err < TOLERANCE_M


@pytest.mark.parametrize("z", [0.0, 1e-9, -0.3, 0.59, 0.61, -0.61, 2.0, -30.0, -1600.0,
                               0.5 + 0.3j, -1.0 + 40.0j])
def test_phi_functions(z: complex) -> None:
    p1, p2, p3, p4 = phis(z)
    if z == 0:
        assert (p1, p2, p3, p4) == pytest.approx((1.0, 0.5, 1 / 6, 1 / 24))
        return
    # phi1 against expm1 (exact-ish), the others by the recurrence phi_{k+1} = (phi_k - 1/k!) / z
    ref1 = cmath.exp(z) - 1 if isinstance(z, complex) else math.expm1(z)
    assert p1 == pytest.approx(ref1 / z, rel=1e-13)
    for k, (a, b) in enumerate(((p1, p2), (p2, p3), (p3, p4)), start=1):
        assert a == pytest.approx(1 / math.factorial(k) + z * b, rel=1e-12, abs=1e-15)
