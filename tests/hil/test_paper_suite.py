"""The paper's five scenarios with every built-in controller, judged against what each can do.

The verdicts below are measured (lockstep, seed 0) and documented in docs/hil.md. Where a
controller cannot meet a scenario's thresholds the test is an expected failure that carries the
measured figures in its reason, never a skip. A change that makes one of them pass shows up as
XPASS(strict), so the table is kept true.
"""

from __future__ import annotations

import pytest

# slow: twenty full runs; one xdist worker, so each runs once (paper_runs)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("paper_runs")]

SCENARIOS = ("exp1", "exp2", "sim1", "sim2", "sim3")
CONTROLLERS = ("lugre", "lugre-tuned", "baseline", "pid")

# (scenario, controller) -> why it fails; every other pair passes its scenario's [expect].
CANNOT = {
    **{
        (s, "lugre"): "lambda as printed adapts slowly: no chatter, but > 0.2 mm after 80 s"
        for s in ("sim1", "sim2", "sim3")
    },
    **{
        (s, "baseline"): "eq. 20 has no friction model: its first approach overshoots beyond "
        "the 2 mm site tolerance (2.7 / 2.4 mm 5-10 s after entering the band), and on exp1 "
        "stick-slip after the speed-down keeps |e| up to 1.1 mm to the end"
        for s in ("exp1", "exp2")
    },
    **{
        (s, "baseline"): "eq. 20 as printed stays 1.6-2.4 mm off on the full machine"
        for s in ("sim1", "sim2", "sim3")
    },
}


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_paper_scenario(paper_runs, scenario: str, controller: str) -> None:
    run = paper_runs.get(scenario, controller)
    m = run.metrics
    figures = (
        f"settle {m['settle_time_s']} s, final |e| {m['final_error_mm']:.3g} mm, "
        f"saturated {m['saturated_fraction']:.0%}, bound switches {m['bound_switches']}"
    )
    assert not run.safety["safe_stop"], run.failures
    assert run.summary["frames"]["missed_steps"] == 0
    if (scenario, controller) in CANNOT:
        assert run.verdict == "fail", f"now passes ({figures}): update CANNOT and docs/hil.md"
        pytest.xfail(f"{CANNOT[scenario, controller]}: {figures}; {run.failures}")
    assert run.verdict == "pass", f"{run.failures} ({figures})"
    assert m["bound_switches"] <= 2, figures  # no chatter between the thrust bounds (commanded)
