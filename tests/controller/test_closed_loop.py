"""Each law closes the loop on the in-process plant (lockstep) on the paper's experiments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.config import load_config
from controller.registry import build_loop
from tests.controller.closed_loop import EXP1, EXP2, SIM1, SIM2, SIM3, Trace, run

LAWS = ("lugre-limited", "lugre-tuned", "baseline-limited", "pid")


@pytest.fixture(scope="module")
def lab_runs() -> dict[tuple[str, str], Trace]:
    return {
        (law, sc.name): run(law, sc) for law in (*LAWS, "lugre", "baseline") for sc in (EXP1, EXP2)
    }


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("exp", ["exp1", "exp2"])
def test_error_converges_on_the_paper_experiments(lab_runs, law: str, exp: str) -> None:
    tr = lab_runs[(law, exp)]
    assert abs(tr.error_m[0]) > 4e-3  # it really starts 4.5-5.5 mm behind
    assert tr.settle_time_s is not None and tr.settle_time_s <= 20.0  # the paper: about 20 s
    assert tr.final_error_m < 0.2e-3  # the paper: below 0.2 mm in the end


@pytest.mark.parametrize("law", [*LAWS, "lugre", "baseline"])
@pytest.mark.parametrize("exp", ["exp1", "exp2"])
def test_thrust_stays_within_assumption_1(lab_runs, law: str, exp: str) -> None:
    tr = lab_runs[(law, exp)]
    u_max = load_config("lab").thrust_max_N
    assert np.all(tr.thrust_N >= 0.0)
    assert np.all(tr.thrust_N <= u_max + 1e-6)
    assert all(o.pressure_Pa <= 31.5e6 + 1e-3 for o in tr.outputs)


@pytest.mark.parametrize("law", ["lugre-limited", "lugre-tuned", "baseline-limited"])
def test_estimates_stay_bounded_inside_their_boxes(lab_runs, law: str) -> None:
    loop = build_loop(law, load_config("lab"))
    base = law.startswith("baseline")
    for exp in ("exp1", "exp2"):
        tr = lab_runs[(law, exp)]
        assert np.all(np.isfinite(tr.load_estimate_N))
        box_f = loop.law.box_F2 if base else loop.law.box_F
        assert np.all((tr.load_estimate_N >= box_f[0]) & (tr.load_estimate_N <= box_f[1]))
        box_j2 = loop.law.box_b if base else loop.law.box_J2
        assert np.all((tr.j2_estimate >= box_j2[0]) & (tr.j2_estimate <= box_j2[1]))
        # the sampled-loop bound |J2_hat - m(k1+k2)| < J2 holds at every step
        p = loop.law.params
        centre = 970.0 * (p.k1_per_s + p.k2_per_s)
        assert np.all(np.abs(tr.j2_estimate - centre) < load_config("lab").viscous_N_s_per_m)
        if not base:
            assert np.all(np.abs(tr.bristle_m) <= p.z_bound_m)


@pytest.mark.parametrize("exp", ["exp1", "exp2"])
def test_lugre_tuned_beats_the_paper(lab_runs, exp: str) -> None:
    """|e| < 0.5 mm for good within 10 s (paper ~20 s), final <= 0.02 mm (paper < 0.2 mm),
    never chattering between the thrust bounds."""
    tr = lab_runs[("lugre-tuned", exp)]
    assert tr.settle_time_s is not None and tr.settle_time_s <= 10.0
    assert tr.final_error_m <= 0.02e-3
    assert tr.bound_switches == 0
    settled = tr.t_s >= tr.settle_time_s
    assert not any(s != "None" for s, ok in zip(tr.saturation, settled, strict=True) if ok)


def test_lugre_tuned_is_smoother_than_the_paper_gains(lab_runs) -> None:
    for exp in ("exp1", "exp2"):
        tuned, paper = lab_runs[("lugre-tuned", exp)], lab_runs[("lugre-limited", exp)]
        assert tuned.ripple_N() < paper.ripple_N()
        assert tuned.final_error_m < paper.final_error_m


@pytest.mark.parametrize("scenario", [SIM1, SIM2, SIM3], ids=lambda s: s.name)
def test_lugre_tuned_converges_on_the_machine(scenario) -> None:
    tr = run("lugre-tuned", scenario)
    assert tr.settle_time_s is not None and tr.settle_time_s <= 20.0
    assert tr.final_error_m < 0.02e-3
    assert tr.bound_switches == 0


def test_limited_paper_gains_chatter_on_the_machine_at_80_ms() -> None:
    """The documented discrete-time limit of the lambda*m reading: Table 2's lambda = 5000 gives
    g_F T / J2 = 15 at T = 80 ms; the thrust switches between its bounds (docs/controller.md)."""
    loop = build_loop("lugre-limited", load_config("machine"))
    assert loop.law.params.gain_F_N_per_m * 0.08 / 8.0002e9 > 10
    tr = run("lugre-limited", SIM1)
    assert tr.bound_switches > 10
    assert math.isfinite(tr.final_error_m)


@pytest.mark.parametrize("scenario", [SIM1, SIM2], ids=lambda s: s.name)
def test_the_paper_lugre_converges_on_the_machine_without_chatter(scenario) -> None:
    """The errors-in-mm reading, thrust bounds only: saturated at the start (the paper: "reached
    the maximum at the beginning"), then never at a bound again, and |e| shrinks steadily."""
    tr = run("lugre", scenario)
    assert any(s == "Upper" for s in tr.saturation[:50])
    late = tr.t_s >= 10.0
    assert all(s == "None" for s, ok in zip(tr.saturation, late, strict=True) if ok)
    assert tr.bound_switches == 0
    mean_abs = [np.mean(np.abs(tr.error_m[(tr.t_s >= a) & (tr.t_s < a + 5)])) for a in (45, 75)]
    assert mean_abs[1] < mean_abs[0] < 2e-3  # still converging after the speed change
    assert tr.final_error_m < 1e-3


def _table2_values(law: str) -> dict:
    table = load_config("lab").law_table(law)
    assert table.pop("estimates") == "table2-ratios"  # the lab's default reading
    return {**table, "estimates": "table2-values"}


def test_the_paper_lugre_settles_on_the_lab_with_the_lab_reading(lab_runs) -> None:
    """Section 5's gains with the initial estimates "set the same way" (Table 2's ratios against
    the lab datasheet): the paper's law settles within its 20 s and ends below 0.2 mm."""
    for exp in ("exp1", "exp2"):
        tr = lab_runs[("lugre", exp)]
        assert tr.settle_time_s is not None and tr.settle_time_s <= 20.0
        assert tr.final_error_m < 0.2e-3


@pytest.mark.parametrize("law", ["lugre", "baseline"])
def test_table2_values_as_printed_do_not_converge_on_the_lab(law: str) -> None:
    """Table 2's J20 = 6e6 N/(mm/s) (120 times the rig's viscous coefficient) and F0 = 4.5 MN
    (5.6 times the lab's u_max): with nothing but the thrust bounds neither law settles."""
    for sc in (EXP1, EXP2):
        tr = run(law, sc, gains=_table2_values(law))
        assert tr.settle_time_s is None
        assert tr.final_error_m > 1e-3


def test_a_user_law_from_module_class_closes_the_loop() -> None:
    tr = run("tests.controller.user_law_example:FeedForwardPI", EXP1)
    assert tr.settle_time_s is not None and tr.settle_time_s <= 20.0
    assert tr.final_error_m < 0.05e-3
