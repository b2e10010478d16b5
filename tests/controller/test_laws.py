"""The pure laws, step by step: bounds, anti-windup, signs, projection, the paper's traps."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import backstepping as bs
from controller import paper
from controller.api import Measurement, Reference
from controller.baseline import BaselineLaw
from controller.config import load_config
from controller.lugre import LuGreLaw, LuGreParams, LuGreState
from controller.pid import PidLaw, PidParams
from controller.registry import build_loop
from protocol.errors import ConfigError

T = 0.08
LAB = load_config("lab")
SPEC = LAB.plant_spec()


def _law(name: str):
    return build_loop(name, LAB).law


@settings(max_examples=200, deadline=None)
@given(
    name=st.sampled_from(
        ["lugre", "lugre-tuned", "lugre-limited", "baseline", "baseline-limited", "pid"]
    ),
    x=st.floats(-1.0, 1.0),
    v=st.floats(-0.05, 0.05),
    xd=st.floats(-1.0, 1.0),
    vd=st.floats(-0.01, 0.01),
    ad=st.floats(-0.01, 0.01),
    steps=st.integers(1, 5),
)
def test_thrust_is_always_inside_the_bounds(name, x, v, xd, vd, ad, steps) -> None:
    law = _law(name)
    m = Measurement(0.0, x, v, 0.0)
    r = Reference(xd, vd, ad)
    s = law.initial_state(m, r)
    for k in range(steps):
        s, cmd = law.step(s, Measurement(k * T, x, v, T if k else 0.0), r)
        assert SPEC.thrust_min_N <= cmd.thrust_N <= SPEC.thrust_max_N


def _lagging(law, steps: int, lag_m: float = 0.05):
    """The rig stuck 50 mm behind: the thrust saturates high for ``steps`` steps."""
    r = Reference(0.2 + lag_m, 1e-3, 0.0)
    m = Measurement(0.0, 0.2, 0.0, 0.0)
    s = law.initial_state(m, r)
    for k in range(steps):
        s, cmd = law.step(s, Measurement(k * T, 0.2, 0.0, T if k else 0.0), r)
    return s, cmd


@pytest.mark.parametrize("name", ["lugre-limited", "lugre-tuned", "baseline-limited"])
def test_adaptation_does_not_wind_up_while_saturated(name: str) -> None:
    law = _law(name)
    base = name.startswith("baseline")
    wide = (
        {"F2_max_N": 100 * SPEC.thrust_max_N, "F20_N": 0.0}
        if base
        else {"F_max_N": 100 * SPEC.thrust_max_N, "F0_N": 0.0}
    )
    law = type(law)(SPEC, dataclasses.replace(law.params, **wide))  # only the freeze protects
    s, cmd = _lagging(law, 200)
    assert cmd.diagnostics.saturation == "Upper"
    load = s.F2_hat_N if base else s.F_hat_N
    assert load <= 1.01 * SPEC.thrust_max_N
    # the error reverses (now 1 mm ahead): the thrust leaves the upper bound at once
    r = Reference(0.199, 1e-3, 0.0)
    s, cmd = law.step(s, Measurement(200 * T, 0.2, 1e-3, T), r)
    assert cmd.thrust_N < SPEC.thrust_max_N
    # without the freeze the estimate winds up and the thrust stays at the bound
    wound = type(law)(SPEC, dataclasses.replace(law.params, freeze_on_saturation=False))
    s2, _ = _lagging(wound, 200)
    load2 = s2.F2_hat_N if base else s2.F_hat_N
    assert load2 > 5 * SPEC.thrust_max_N
    _, cmd2 = wound.step(s2, Measurement(200 * T, 0.2, 1e-3, T), r)
    assert cmd2.thrust_N == SPEC.thrust_max_N


def test_the_freeze_is_reported() -> None:
    law = _law("lugre-tuned")  # F0 = 0: the adaptation itself drives the thrust to the bound
    _, cmd = _lagging(law, 50)
    assert cmd.diagnostics.saturation == "Upper" and cmd.diagnostics.adaptation_frozen


def test_pid_integrator_does_not_wind_up() -> None:
    pid = _law("pid")
    s, cmd = _lagging(pid, 200)
    assert cmd.diagnostics.adaptation_frozen
    assert s.integral_N <= SPEC.thrust_max_N
    _, cmd = pid.step(s, Measurement(200 * T, 0.2, 1e-3, T), Reference(0.199, 1e-3))
    assert cmd.thrust_N < SPEC.thrust_max_N
    s_free = PidLaw(SPEC, PidParams(kp_N_per_m=5e7, ki_N_per_m_s=2.5e7))
    assert s_free.params.ki_N_per_m_s > 0


def test_partial_adaptation_reaches_the_bound_exactly() -> None:
    assert bs.admissible_fraction(SPEC, 2 * SPEC.thrust_max_N, 0.0) == pytest.approx(0.5)
    assert bs.admissible_fraction(SPEC, 2 * SPEC.thrust_max_N, 1.5 * SPEC.thrust_max_N) == 0.0
    assert bs.admissible_fraction(SPEC, 0.5 * SPEC.thrust_max_N, 2 * SPEC.thrust_max_N) == 1.0
    assert bs.admissible_fraction(SPEC, -100.0, 100.0) == pytest.approx(0.5)


def test_signs_of_eq_16_with_tilde_estimate_minus_true() -> None:
    """Ahead of the trajectory (e2 > 0): less load, less viscous and bristle estimate."""
    law = LuGreLaw(
        SPEC,
        LuGreParams(
            **paper.adaptation_gains(970, 1000, 1000, 1000, 200),
            F0_N=300e3,
            J10_N_per_m=4e9,
            J20_N_s_per_m=5e6,
            stability_margin=0.0,
        ),
    )
    s0 = LuGreState(300e3, 4e9, 5e6, 1e-5)
    s1, cmd = law.step(s0, Measurement(1.0, 0.2001, 1e-3, T), Reference(0.2, 1e-3))
    assert cmd.diagnostics.speed_error_m_per_s > 0
    assert s1.F_hat_N < s0.F_hat_N
    assert s1.J2_hat_N_s_per_m < s0.J2_hat_N_s_per_m
    assert s1.J1_hat_N_per_m < s0.J1_hat_N_per_m  # regressor z_hat > 0
    # the J1 law uses z_hat (z_tilde is unknowable): with z_hat = 0 J1 does not move
    law0 = LuGreLaw(SPEC, dataclasses.replace(law.params, gain_z=0.0))
    s2, _ = law0.step(
        LuGreState(300e3, 4e9, 5e6, 0.0), Measurement(1.0, 0.2001, 0.0, T), Reference(0.2, 0.0)
    )
    assert s2.J1_hat_N_per_m == 4e9


def test_e1_dot_uses_the_measured_velocity() -> None:
    err = bs.errors(1.5, Measurement(0.0, 0.201, 2e-3, T), Reference(0.2, 1e-3))
    assert err.e1_dot_m_per_s == pytest.approx(1e-3)
    assert err.e2_m_per_s == pytest.approx(2e-3 - (1e-3 - 1.5 * 1e-3))


def test_printed_eq_16_adapts_almost_nothing_and_the_reading_does() -> None:
    """60 s at 1 mm/s of e2: lambda/m moves F_hat by 0.06 N in SI, 62 N in (N, mm); the lab load is
    300 kN and the paper's F0 4.5 MN. lambda*m (N, mm) moves it 9.7e5 N per second."""
    printed = paper.printed_gains(970, 1000)
    assert printed["si_N_per_m"] * 1e-3 * 60 < 0.1
    assert printed["n_mm_N_per_m"] * 1e-3 * 60 < 100
    reading = paper.adaptation_gains(970, 1000, 1000, 1000, 200)["gain_F_N_per_m"]
    assert reading * 1e-3 == pytest.approx(9.7e5)


def test_the_paper_j20_is_projected_into_the_stable_box() -> None:
    law = _law("lugre-limited")
    s = law.initial_state(Measurement(0.0, 0.2, 0.0, 0.0), Reference(0.205, 1e-3))
    centre = 970 * (1.5 + 3.0)
    assert law.params.J20_N_s_per_m == 6e9
    assert abs(s.J2_hat_N_s_per_m - centre) <= 0.5 * LAB.viscous_N_s_per_m + 1e-6
    assert s.F_hat_N == SPEC.thrust_max_N  # the paper's F0 = 4.5 MN, projected onto [0, u_max]


def test_viscous_match_cancels_the_velocity_in_the_thrust() -> None:
    """lugre-tuned: m(k1+k2) = J2_hat, so the thrust does not depend on the velocity estimate
    (except through the adaptation and the observer, which start from zero here)."""
    law = _law("lugre-tuned")
    p = law.params
    assert 970.0 * (p.k1_per_s + p.k2_per_s) == pytest.approx(p.J20_N_s_per_m)
    s = LuGreState(300e3, p.J10_N_per_m, p.J20_N_s_per_m, 0.0)
    r = Reference(0.2, 1e-3)
    u = [law.step(s, Measurement(0.0, 0.2, v, 0.0), r)[1].thrust_N for v in (0.9e-3, 1.1e-3)]
    assert u[0] == pytest.approx(u[1], rel=1e-9)


@pytest.mark.parametrize(
    ("name", "fields"),
    [
        ("lugre", ("J10_N_per_m", "J20_N_s_per_m", "F0_N", "sigma0_N_per_m", "stiction_N")),
        ("baseline", ("F20_N", "b0_N_s_per_m")),
    ],
)
def test_the_lab_reading_sets_the_estimates_as_table2_chose_them(
    name: str, fields: tuple[str, ...]
) -> None:
    """``table2-ratios``: Table 2's ratio of each initial estimate to the true value, taken
    against the lab datasheet (never the emulator's file); a field given overrides it."""
    p = _law(name).params
    expected = {
        "J10_N_per_m": 0.8 * LAB.sigma0_N_per_m,  # = the paper's lab J1 = 4e6 N/mm
        "J20_N_s_per_m": 6e9 / (2e5 + 8e9) * LAB.viscous_N_s_per_m,
        "F0_N": 1.125 * LAB.load_N,
        "F20_N": 1.125 * LAB.load_N,
        "b0_N_s_per_m": LAB.viscous_N_s_per_m,
        "sigma0_N_per_m": LAB.sigma0_N_per_m,
        "stiction_N": LAB.stiction_N,
    }
    for field in fields:
        assert getattr(p, field) == pytest.approx(expected[field], rel=1e-12), field
    key = fields[1]
    table = {**LAB.law_table(name), key: 1.0e8}
    assert getattr(build_loop(name, LAB, gains=table).law.params, key) == 1.0e8
    bad = {**LAB.law_table(name), "estimates": "as-printed"}
    with pytest.raises(ConfigError, match="estimates = 'as-printed' is not one of"):
        build_loop(name, LAB, gains=bad)
    no_load = dataclasses.replace(LAB, load_N=0.0)
    with pytest.raises(ConfigError, match="needs load_N"):
        build_loop(name, no_load)


@pytest.mark.parametrize("name", ["lugre", "baseline"])
def test_the_paper_laws_keep_only_the_thrust_bounds(name: str) -> None:
    """``lugre``/``baseline``: the paper's initial estimates unprojected, no freeze, and the
    estimate winds up beyond the thrust bound while the rig is stuck (no anti-windup)."""
    table = {**LAB.law_table(name), "estimates": "table2-values"}
    unprojected = build_loop(name, LAB, gains=table).law
    s = unprojected.initial_state(Measurement(0.0, 0.2, 0.0, 0.0), Reference(0.205, 1e-3))
    load0 = s.F2_hat_N if name == "baseline" else s.F_hat_N
    assert load0 == 4.5e6 > SPEC.thrust_max_N  # F0 as printed, above the lab's u_max
    law = _law(name)
    s, cmd = _lagging(law, 400, lag_m=0.5)
    assert cmd.thrust_N == SPEC.thrust_max_N and not cmd.diagnostics.adaptation_frozen
    load = s.F2_hat_N if name == "baseline" else s.F_hat_N
    assert load > load0


def test_errors_in_mm_reading_multiplies_errors_in_mm_by_m() -> None:
    """m = 3e5 on errors in mm: the feedback is m (1 + k1 k2) = 1.65 MN per mm of e1; the load
    adapts by lambda N/s per mm/s of e2; h = -(lambda4/m) e2."""
    machine = load_config("machine")
    law = build_loop("lugre", machine).law
    p = law.params
    assert law.feedback_mass_kg == pytest.approx(3e5 / 1e-3)
    assert law.feedback_mass_kg * (1 + p.k1_per_s * p.k2_per_s) * 1e-3 == pytest.approx(1.65e6)
    assert p.gain_F_N_per_m * 1e-3 == pytest.approx(5000.0)
    assert p.gain_J2_N_s2_per_m3 * 1e-9 == pytest.approx(5000.0)
    assert p.gain_z == pytest.approx(200 / 3e5)
    s = LuGreState(4e6, 4e10, 6e9, 0.0)
    r = Reference(0.1, 0.0, 0.0)
    _, at = law.step(s, Measurement(0.0, 0.1, 0.0, 0.0), r)
    _, behind = law.step(s, Measurement(0.0, 0.1 - 1e-3, 0.0, 0.0), r)
    assert behind.thrust_N - at.thrust_N == pytest.approx(1.65e6)
    for reading in paper.READINGS[:3]:
        _, _, m_fb = paper.reading_gains(reading, 3e5, (1.0,), 1.0)
        assert m_fb == 3e5


def test_baseline_follows_eq_20() -> None:
    law = BaselineLaw.from_config(
        SPEC, {"lambda5": 1000.0, "lambda6": 1000.0, "F20_N": 3e5, "b0_N_s_per_m": 1e6}
    )
    s = law.initial_state(Measurement(0.0, 0.2, 0.0, 0.0), Reference(0.2, 0.0))
    m, r = Measurement(0.0, 0.2, 1e-3, 0.0), Reference(0.2, 1e-3, 0.0)
    _, cmd = law.step(s, m, r)
    assert cmd.thrust_N == pytest.approx(3e5 + 1e6 * 1e-3)  # e1 = e2 = 0, a_d = 0


def test_pure_cores_import_no_bus_rig_or_viewer() -> None:
    code = (
        "import sys\n"
        "import controller.api, controller.lugre, controller.baseline, controller.pid, "
        "controller.estimators, controller.trajectory, controller.loop, controller.paper, "
        "controller.backstepping, controller.config, controller.registry\n"
        "bad = [m for m in ('can', 'zenoh', 'rerun', 'rig_emulator', 'bench') "
        "if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_controller_never_imports_the_rig_or_the_bench() -> None:
    import ast
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[2] / "controller"
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert not name.startswith(("rig_emulator", "bench")), f"{path}: {name}"
