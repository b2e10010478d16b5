"""The compressible plant's closed-form (arrowhead) substep against the general 7x7 decomposition.

States are sampled from real runs of both hydraulic rigs (start-up, break-away, sliding with a
command ripple, stick-slip); every sampled substep is taken both ways.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from rig_emulator import arrowhead, compressible
from rig_emulator.params import load_rig
from tests.rig_emulator.reference import (
    PERIOD_S,
    machine_commands,
    run_plant,
    scenario_lab_60s,
)


def _samples(rig: str, steps: int) -> list[tuple[Any, list[float], float, list[float]]]:
    p = load_rig(rig)
    if rig == "lab-hydraulic":
        commands, x0 = scenario_lab_60s(p, PERIOD_S), 0.1995
    else:
        commands, x0 = machine_commands(p, 60.0, 11, 2.0, 30.0), 0.1
    seen: list[tuple[Any, list[float], float, list[float]]] = []
    original = compressible.step

    def spy(k: Any, y: list[float], h: float, scale: list[float]) -> tuple[list[float], float]:
        seen.append((k, list(y), h, list(scale)))
        return original(k, y, h, scale)

    compressible.step = spy
    try:
        # start-up and break-away, then stick-slip (lab: 18-30 s)
        run_plant(p, commands[:steps], PERIOD_S, x0)
        if rig == "lab-hydraulic":
            run_plant(p, commands[225:300], PERIOD_S, x0)
    finally:
        compressible.step = original
    return seen[::3]


def _both(k: Any, y: list[float], h: float, scale: list[float]) -> Iterator[tuple[Any, ...]]:
    saved = compressible.USE_ARROWHEAD
    try:
        for fast in (False, True):
            compressible.USE_ARROWHEAD = fast
            k.cache = None
            yield compressible.step(k, y, h, scale)
    finally:
        compressible.USE_ARROWHEAD = saved


@pytest.mark.parametrize("rig", ["lab-hydraulic", "machine-hydraulic"])
def test_the_closed_form_substep_is_the_general_one(rig: str) -> None:
    samples = _samples(rig, 120)
    fast = compared = 0
    for k, y, h, scale in samples:
        _f0, jac = compressible.derivative(k, y, jacobian=True)
        assert jac is not None
        if arrowhead.decompose(k, jac, scale) is None:
            continue
        fast += 1
        (y_gen, e_gen), (y_fast, e_fast) = _both(k, y, h, scale)
        if e_gen > compressible.DEFAULT_TOLERANCE_M:
            continue  # a rejected attempt: only its size matters
        compared += 1
        diff = max(
            abs(a - b) * s * (0.1 if i == 1 else 1.0)
            for i, (a, b, s) in enumerate(zip(y_gen, y_fast, scale, strict=True))
        )
        # m (position-equivalents): the two differ only in how C(x) follows the stroke
        assert diff < 0.5 * compressible.DEFAULT_TOLERANCE_M, (y, h, y_gen, y_fast)
        assert e_fast == pytest.approx(e_gen, rel=0.05, abs=1e-11)
    assert fast >= 0.9 * len(samples)  # the closed form really carries the runs
    assert compared > 50


@pytest.mark.parametrize("rig", ["lab-hydraulic", "machine-hydraulic"])
def test_eigenpairs_satisfy_the_scaled_jacobian(rig: str) -> None:
    for k, y, _h, scale in _samples(rig, 40)[::4]:
        _f0, jac = compressible.derivative(k, y, jacobian=True)
        assert jac is not None
        ah = arrowhead.decompose(k, jac, scale)
        if ah is None:
            continue
        sc = np.asarray(scale)
        js = np.array(jac) * sc[:, None] / sc[None, :]
        core = [1, *ah.spokes]
        a4 = js[np.ix_(core, core)]
        for lam, right, left, norm in zip(ah.lam, ah.right, ah.left, ah.norm, strict=True):
            w = np.array([1.0, *right])
            ell = np.array([1.0 / norm, *left[: len(ah.spokes)]])  # l / (l . w)
            assert ell @ w == pytest.approx(1.0, rel=1e-9)
            scale_w = np.abs(a4) @ np.abs(w) + abs(lam) * np.abs(w)
            assert np.all(np.abs(a4 @ w - lam * w) <= 1e-9 * scale_w + 1e-300)
            scale_l = np.abs(ell) @ np.abs(a4) + abs(lam) * np.abs(ell)
            assert np.all(np.abs(ell @ a4 - lam * ell) <= 1e-9 * scale_l + 1e-300)


def _interval(rig: str) -> compressible.Interval:
    return compressible.Interval(load_rig(rig), 1, 10e6, 10e6, 10e6)


def test_an_oscillatory_pair_is_decomposed_in_complex_arithmetic() -> None:
    k = _interval("lab-hydraulic")
    jac = [[0.0] * 7 for _ in range(7)]
    jac[0][1] = 1.0
    # a stiff speed (-5e4 /s) and a slow bristle-chamber pair that oscillates
    jac[1][1], jac[1][2], jac[1][3], jac[1][4] = -5e4, -4e6, -9e4, -7e4
    jac[2][1], jac[2][2] = 1.0, 78.0
    jac[3][1], jac[3][3], jac[3][5] = -1.0, -0.03, 0.02
    jac[4][1], jac[4][4], jac[4][6] = 1.0, -0.004, 0.003
    jac[5][5], jac[6][6] = -33.3, -20.0
    ah = arrowhead.decompose(k, jac, [1.0] * 7)
    assert ah is not None
    assert any(isinstance(lam, complex) and abs(lam.imag) > 1.0 for lam in ah.lam)
    expected = np.linalg.eigvals(np.array(jac)[1:5, 1:5])
    got = np.sort_complex(np.array(ah.lam, dtype=complex))
    assert np.allclose(got, np.sort_complex(expected), rtol=1e-10)


def test_where_the_structure_does_not_hold_the_general_decomposition_is_used() -> None:
    k = _interval("lab-hydraulic")
    y = [0.2, 1e-3, 1e-5, 12e6, 10e6, 12e6, 10e6]
    scale = compressible.scales(k, y[0])
    _f0, jac = compressible.derivative(k, y, jacobian=True)
    assert jac is not None
    assert arrowhead.decompose(k, jac, scale) is not None
    k.stop = 1  # held at an end stop: speed frozen, no arrow
    _f0, jac = compressible.derivative(k, y, jacobian=True)
    assert jac is not None
    assert arrowhead.decompose(k, jac, scale) is None
    assert np.isfinite(compressible.step(k, y, 0.01, scale)[1])
