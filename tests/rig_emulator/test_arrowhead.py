"""The compressible plant's scalar kernel (arrowhead) against the general 7x7 decomposition.

States are sampled from real runs of both hydraulic rigs (start-up, break-away, sliding with a
command ripple, stick-slip, load steps, reversal); every sampled substep is taken both ways. An
underdamped variant of the lab rig makes the oil column and the bristles oscillate (complex
eigenvalues).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from rig_emulator import compressible
from rig_emulator.numerics import compressible_substep as arrowhead
from rig_emulator.params import RigParams, load_rig
from tests.rig_emulator.reference import (
    PERIOD_S,
    Command,
    machine_commands,
    run_plant,
    scenario_lab_60s,
)

Sample = tuple[compressible.Interval, tuple[float, ...], float]


def _underdamped() -> RigParams:
    p = load_rig("lab-hydraulic")
    return replace(p, sigma2_N_s_per_m=2e6)  # the oil column and the bristles ring


def _case(rig: str) -> tuple[RigParams, list[Command], float]:
    if rig == "machine-hydraulic":
        p = load_rig(rig)
        return p, machine_commands(p, 60.0, 11, 2.0, 30.0), 0.1
    p = _underdamped() if rig == "underdamped" else load_rig("lab-hydraulic")
    return p, scenario_lab_60s(p, PERIOD_S), 0.1995


def _samples(rig: str, every: int = 3) -> list[Sample]:
    """(interval, state, substep length) of every ``every``-th substep the kernel took (the
    interpreter's kernel, whose calls can be watched)."""
    p, commands, x0 = _case(rig)
    seen: list[Sample] = []
    current: list[compressible.Interval] = []
    interval, stage = compressible.Interval, arrowhead.stage

    class Recorded(compressible.Interval):
        def __init__(self, *args: Any) -> None:
            super().__init__(*args)
            current[:] = [self]

    def spy_stage(c: Any, dec: Any, y: tuple[float, ...], h: float) -> Any:
        seen.append((current[0], y, h))
        return stage(c, dec, y, h)

    compressible.Interval = Recorded  # type: ignore[misc]
    arrowhead.stage = spy_stage
    saved = compressible.USE_COMPILED
    compressible.USE_COMPILED = False
    try:
        run_plant(p, commands, PERIOD_S, x0)
    finally:
        compressible.Interval, arrowhead.stage = interval, stage  # type: ignore[misc]
        compressible.USE_COMPILED = saved
    return seen[::every]


def _kernel(k: compressible.Interval, y: tuple[float, ...], h: float) -> Any:
    dec = arrowhead.decompose(k.consts, y)
    assert dec[0]
    return dec, arrowhead.stage(k.consts, dec, y, h)


@pytest.mark.parametrize("rig", ["lab-hydraulic", "machine-hydraulic", "underdamped"])
def test_the_kernel_substep_is_the_general_one(rig: str) -> None:
    samples = _samples(rig)
    compared = oscillating = 0
    for k, y, h in samples:
        dec, (y_fast, e_fast) = _kernel(k, y, h)
        k.stop, k.cache = 0, None
        scale = compressible.scales(k, y[0])
        y_gen, e_gen = compressible.step(k, list(y), h, scale)
        if e_gen > compressible.DEFAULT_TOLERANCE_M:
            continue  # a rejected attempt: only its size matters
        compared += 1
        oscillating += any(e[0].imag != 0.0 for e in dec[18])
        diff = max(
            abs(a - b) * s * (0.1 if i == 1 else 1.0)
            for i, (a, b, s) in enumerate(zip(y_gen, y_fast, scale, strict=True))
        )
        # m (position-equivalents): the two differ only in how C(x) follows the stroke
        assert diff < 0.5 * compressible.DEFAULT_TOLERANCE_M, (y, h, y_gen, y_fast)
        assert e_fast == pytest.approx(e_gen, rel=0.05, abs=1e-11)
    assert compared > 50
    if rig == "underdamped":
        assert oscillating > 10  # the complex arithmetic really ran


@pytest.mark.parametrize("rig", ["lab-hydraulic", "machine-hydraulic", "underdamped"])
def test_eigenpairs_satisfy_the_scaled_jacobian(rig: str) -> None:
    for k, y, h in _samples(rig, every=40):
        dec, _ = _kernel(k, y, h)
        k.stop = 0
        _f0, jac = compressible.derivative(k, list(y), jacobian=True)
        assert jac is not None
        sc = np.asarray(compressible.scales(k, y[0]))
        js = np.array(jac) * sc[:, None] / sc[None, :]
        core = [1, 2, 3, 4] if k.cylinder else [1, 2, 3]
        a4 = js[np.ix_(core, core)]
        for lam, rz, rt, rl, lv, lz, lt, ll, _ldt, _ldl in dec[18]:
            w = np.array([1.0, rz, rt, rl][: len(core)])
            ell = np.array([lv, lz, lt, ll][: len(core)])  # l / (l . w)
            assert ell @ w == pytest.approx(1.0, rel=1e-9)
            scale_w = np.abs(a4) @ np.abs(w) + abs(lam) * np.abs(w)
            assert np.all(np.abs(a4 @ w - lam * w) <= 1e-9 * scale_w + 1e-300)
            scale_l = np.abs(ell) @ np.abs(a4) + abs(lam) * np.abs(ell)
            assert np.all(np.abs(ell @ a4 - lam * ell) <= 1e-9 * scale_l + 1e-300)


@pytest.mark.parametrize("rig", ["lab-hydraulic", "machine-hydraulic"])
def test_a_whole_run_with_the_kernel_is_the_run_without_it(rig: str) -> None:
    p, commands, x0 = _case(rig)
    fast = run_plant(p, commands, PERIOD_S, x0)
    saved = compressible.USE_ARROWHEAD
    compressible.USE_ARROWHEAD = False
    try:
        general = run_plant(p, commands, PERIOD_S, x0)
    finally:
        compressible.USE_ARROWHEAD = saved
    assert np.max(np.abs(fast[:, 1] - general[:, 1])) < 0.2e-6  # m
    assert np.max(np.abs(fast[:, 4] - general[:, 4])) < 2e3  # Pa, of 10-20 MPa


def test_the_rates_are_the_general_derivative() -> None:
    for k, y, _h in _samples("lab-hydraulic", every=50):
        k.stop = 0
        expected, _ = compressible.derivative(k, list(y))
        got = arrowhead.rates(k.consts, y)
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_where_the_structure_does_not_hold_the_general_decomposition_is_used() -> None:
    p = load_rig("lab-hydraulic")
    k = compressible.Interval(p, 1, 10e6, 10e6, 10e6)
    c = k.consts
    y = (0.2, 1e-3, 1e-5, 12e6, 10e6, 12e6, 10e6)
    assert arrowhead.decompose(c, y)[0]
    # a bristle exactly at its steady deflection at rest: dz'/dv = 0, not a spoke
    z_steady = p.stiction_force_N / p.sigma0_N_per_m
    assert not arrowhead.decompose(c, (0.2, 0.0, z_steady, 14e6, 10e6, 14e6, 10e6))[0]
    # the plant still advances through the general path, finite and at rest
    from rig_emulator.plant import PlantState, advance

    state = PlantState(0.0, 0.2, 0.0, z_steady, 14e6, 10e6, 1)
    out = advance(
        p, state, thrust_pressure_setpoint_Pa=14e6, load_force_N=254e3, group_mask=1, dt_s=0.08
    )
    assert np.isfinite([out.position_m, out.velocity_m_per_s, out.thrust_pressure_Pa]).all()
