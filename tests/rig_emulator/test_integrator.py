"""The integrator's accuracy claim: position within 1 um of scipy Radau (rtol 1e-10).

The Radau solutions are a golden file, ``golden/radau_reference.npz``, written by
``python benchmarks/plant_golden.py radau`` (scipy is needed only there): the commands of every case
and Radau's states at each 80 ms step boundary. The lab case is a whole 60 s experiment: start
from rest below break-away, sliding with a controller-like command ripple every step, stick-slip
around the break-away force, a +100 kN load step at 30 s, a reversal and a stop; the same commands
drive the compressible lab rig. The Radau reference restarts at every command change, with an
analytic Jacobian.
"""

from __future__ import annotations

import cmath
import math
from pathlib import Path

import numpy as np
import pytest

from rig_emulator.numerics.ideal_substep import phis
from tests.rig_emulator.reference import commands_from_array, radau_case_params, run_plant

PERIOD_S = 0.08
TOLERANCE_M = 1e-6  # the claim: 1 um over a whole experiment
GOLDEN = Path(__file__).resolve().parent / "golden" / "radau_reference.npz"


def _compare(case: str) -> tuple[np.ndarray, np.ndarray, float]:
    golden = np.load(GOLDEN)
    commands = commands_from_array(golden[f"{case}_commands"])
    ref = golden[f"{case}_radau"]
    ours = run_plant(radau_case_params(case), commands, PERIOD_S, float(golden[f"{case}_x0"]))
    assert ours.shape == ref.shape
    return ours, ref, float(np.max(np.abs(ours[:, 1] - ref[:, 1])))


@pytest.mark.parametrize("case", ["lab_60s", "lab_hydraulic_60s"])
def test_lab_60_s_experiment_within_1_um_of_radau(case: str) -> None:
    ours, ref, err = _compare(case)
    assert len(ref) == 751
    # the scenario really covers the regimes it claims
    v = ref[:, 2]
    assert np.any(np.abs(v[:30]) < 1e-6)  # rest / pre-sliding at the start
    assert v.max() > 0.8e-3
    stick_slip = v[(ref[:, 0] > 18.0) & (ref[:, 0] < 30.0)]
    assert np.any(np.abs(stick_slip) < 1e-5) and np.any(stick_slip > 0.3e-3)
    if case == "lab_60s":
        assert v.min() < -0.4e-3  # pushed back (the compressible rig's valves hold it instead)
    print(f"{case}: max |x - x_Radau| = {err * 1e9:.2f} nm")
    assert err < TOLERANCE_M
    assert np.max(np.abs(ours[:, 3] - ref[:, 3])) < 0.1 * TOLERANCE_M  # bristle too


@pytest.mark.parametrize("case", ["machine_8s", "machine_hydraulic_20s"])
def test_machine_within_1_um_of_radau_with_an_earth_pressure_step(case: str) -> None:
    _ours, ref, err = _compare(case)
    assert ref[-1, 1] - ref[0, 1] > 1e-3  # it advances
    print(f"{case}: max |x - x_Radau| = {err * 1e9:.2f} nm")
    assert err < TOLERANCE_M


def test_underdamped_parameters_use_the_complex_branch_and_stay_accurate() -> None:
    p = radau_case_params("lab_underdamped")
    c = (p.sigma1_N_s_per_m + p.sigma2_N_s_per_m) / p.mass_kg
    assert (c / 2) ** 2 < p.sigma0_N_per_m / p.mass_kg  # complex eigenvalues at rest
    _ours, _ref, err = _compare("lab_underdamped")
    assert err < TOLERANCE_M


def test_golden_commands_are_the_cases_of_the_reference() -> None:
    """The golden file was written from today's cases (else: regenerate it)."""
    from tests.rig_emulator.reference import commands_array, radau_cases

    golden = np.load(GOLDEN)
    for name, (_p, commands, x0) in radau_cases().items():
        assert np.array_equal(golden[f"{name}_commands"], commands_array(commands)), name
        assert float(golden[f"{name}_x0"]) == x0


@pytest.mark.parametrize(
    "z", [0.0, 1e-9, -0.3, 0.59, 0.61, -0.61, 2.0, -30.0, -1600.0, 0.5 + 0.3j, -1.0 + 40.0j]
)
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
