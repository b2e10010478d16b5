"""A DUT that is an FMU: the PI law of tests/fmi/pi_law.c, compiled here with the system's C
compiler, as ``--law fmu:PATH.fmu`` — its steps, the ``[fmu]`` mapping, the model-description
check (one line, exit 2) and what a misbehaving native FMU ends as (a latched DUT fault)."""

from __future__ import annotations

import math
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from controller.api import Measurement, Reference
from controller.config import load_config
from controller.fmu_law import FmuLaw
from controller.fmu_model import check_spec
from controller.node import ControllerNode
from controller.registry import build_loop, describe
from protocol.errors import ConfigError, LawError, LawOverrunError
from tests.controller import closed_loop
from tests.controller.test_node import Peer, _step, _thrust
from tests.fmi import c_fmu

pytestmark = pytest.mark.xdist_group("fmu-c")
CFG = load_config("lab")
PLANT = CFG.plant_spec()
T = CFG.period_s
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return c_fmu.build_library(tmp_path_factory.mktemp("pi-lib"))


@pytest.fixture(scope="module")
def pi(library: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return c_fmu.pi_fmu(tmp_path_factory.mktemp("pi") / "pi.fmu", library)


def _drive(law: FmuLaw, n: int, *, x_m: float = 0.2, x_d_m: float = 0.2005) -> list[float]:
    ref = Reference(x_d_m, 1e-3)
    state = law.initial_state(Measurement(0.0, x_m, 0.0, 0.0), ref)
    thrusts = []
    for k in range(n):
        m = Measurement(k * T, x_m, 0.0, T if k else 0.0)
        state, command = law.step(state, m, ref)
        thrusts.append(command.thrust_N)
    return thrusts


def _pi_thrusts(n: int, kp: float = 1e8, ki: float = 5e7, kff: float = 5e7) -> list[float]:
    """What pi_law.c computes, in Python: kp e + ki * sum(e dt) + kff v_d."""
    e, integral, out = 0.2005 - 0.2, 0.0, []
    for k in range(n):
        integral += e * (T if k else 0.0)
        out.append(kp * e + ki * integral + kff * 1e-3)
    return out


def test_the_c_fmu_is_stepped_once_per_period_with_the_laws_inputs(pi: Path) -> None:
    law = FmuLaw(check_spec(f"fmu:{pi}", {}), PLANT)
    try:
        assert _drive(law, 6) == pytest.approx(_pi_thrusts(6), rel=1e-12)
        again = _drive(law, 3)  # a new run: the FMU is reset, its integral starts from zero
        assert again == pytest.approx(_pi_thrusts(3), rel=1e-12)
    finally:
        law.close()


def test_the_fmu_table_maps_names_units_and_start_values(library: Path, tmp_path: Path) -> None:
    fmu = c_fmu.pi_fmu(
        tmp_path / "mm.fmu", library, variables=c_fmu.renamed(position_m="x_mm", thrust_N="F_kN")
    )
    table = {
        "inputs": {"position_m": "x_mm"},
        "outputs": {"thrust_N": "F_kN"},
        "scale": {"position_m": 1000.0, "reference_position_m": 1000.0, "thrust_N": 1e-3},
        "start": {"kp_N_per_m": 2e8},
    }
    law = FmuLaw(check_spec(f"fmu:{fmu}", table), PLANT)
    try:
        # positions in mm into a law whose gains are per metre: kp sees the error x 1000, and the
        # thrust it gives in "kN" is read x 1000; with kp = 2e8 from [fmu.start] (not 1e8)
        got = _drive(law, 4)
    finally:
        law.close()
    want = [1e3 * v for v in _pi_thrusts(4, kp=2e8 * 1e3, ki=5e7 * 1e3)]
    assert got == pytest.approx(want, rel=1e-12)


def test_the_c_fmu_closes_the_loop_on_the_labs_plant(pi: Path) -> None:
    loop = build_loop(f"fmu:{pi}", CFG)  # in the law host, like a user's law
    try:
        trace = closed_loop.run("fmu", closed_loop.EXP1, loop=loop)
    finally:
        loop.law.close()
    assert trace.final_error_m < 0.5e-3
    assert trace.settle_time_s is not None


def test_a_run_records_the_fmus_interface(pi: Path) -> None:
    info = describe(f"fmu:{pi}", CFG)
    assert info["class"] == "fmu"
    assert info["fmu"]["model_name"] == "pi_law"
    assert info["fmu"]["outputs"] == {"thrust_N": "thrust_N", "load_estimate_N": "load_estimate_N"}


@pytest.mark.parametrize(
    ("variables", "table", "says"),
    [
        (c_fmu.renamed(position_m="x"), {}, "variable 'position_m' is not in its modelDescription"),
        (
            c_fmu.VARIABLES,
            {"inputs": {"velocity_m_per_s": "v_est"}},
            "variable 'v_est' (role velocity_m_per_s) is not in",
        ),
        (
            c_fmu.changed("thrust_N", causality="local"),
            {},
            "variable 'thrust_N' has causality 'local', expected 'output'",
        ),
        (
            c_fmu.changed("period_s", type="Integer", variability="discrete", start=0),
            {},
            "variable 'period_s' is of type Integer, expected Real",
        ),
        (c_fmu.VARIABLES, {"start": {"kq": 1.0}}, "[fmu.start] 'kq' is not a variable"),
        (c_fmu.VARIABLES, {"start": {"fault": 1.5}}, "fault = 1.5 does not fit its type Integer"),
        (
            c_fmu.VARIABLES,
            {"start": {"position_m": 1.0}},
            "[fmu.start] 'position_m' has causality 'input'",
        ),
        (c_fmu.VARIABLES, {"inputs": {"speed": "v"}}, "[fmu].inputs: unknown role 'speed'"),
        (c_fmu.VARIABLES, {"scale": {"thrust_N": 0}}, "[fmu].scale.thrust_N: 0 must be"),
    ],
)
def test_a_model_description_that_does_not_fit_is_one_line_naming_the_variable(
    library: Path, tmp_path: Path, variables: tuple, table: dict, says: str
) -> None:
    fmu = c_fmu.pi_fmu(tmp_path / "bad.fmu", library, variables=variables)
    with pytest.raises(ConfigError) as caught:
        build_loop(f"fmu:{fmu}", CFG, gains=table)
    assert says in str(caught.value)
    assert "\n" not in str(caught.value)


def test_an_unconnected_input_is_left_alone(library: Path, tmp_path: Path) -> None:
    fmu = c_fmu.pi_fmu(
        tmp_path / "no-acc.fmu",
        library,
        variables=tuple(v for v in c_fmu.VARIABLES if v.name != "reference_acceleration_m_per_s2"),
    )
    itf = check_spec(f"fmu:{fmu}", {"inputs": {"reference_acceleration_m_per_s2": ""}})
    assert "reference_acceleration_m_per_s2" not in {p.role for p in itf.inputs}


def test_what_is_not_a_co_simulation_fmu_for_this_platform_is_refused(
    library: Path, tmp_path: Path
) -> None:
    me = c_fmu.pi_fmu(tmp_path / "me.fmu", library, cosimulation=False)
    with pytest.raises(ConfigError, match="no co-simulation interface \\(model exchange\\)"):
        check_spec(f"fmu:{me}", {})
    win = c_fmu.pi_fmu(tmp_path / "win.fmu", library, platform="win64")
    with pytest.raises(ConfigError, match=r"no binary binaries/linux64/pi_law\.so .*it has: win64"):
        check_spec(f"fmu:{win}", {})
    (tmp_path / "text.fmu").write_text("not a zip")
    with pytest.raises(ConfigError, match="is not an FMU \\(not a zip archive\\)"):
        check_spec(f"fmu:{tmp_path / 'text.fmu'}", {})
    with zipfile.ZipFile(tmp_path / "empty.fmu", "w") as archive:
        archive.writestr("readme.txt", "no description")
    with pytest.raises(ConfigError, match=r"cannot read its modelDescription\.xml"):
        check_spec(f"fmu:{tmp_path / 'empty.fmu'}", {})
    with pytest.raises(ConfigError, match="no such file"):
        check_spec(f"fmu:{tmp_path / 'none.fmu'}", {})


def test_the_controller_cli_refuses_a_misfit_fmu_with_exit_2(library: Path, tmp_path: Path) -> None:
    fmu = c_fmu.pi_fmu(tmp_path / "x.fmu", library, variables=c_fmu.renamed(thrust_N="u"))
    done = subprocess.run(
        [sys.executable, "-m", "controller", "--law", f"fmu:{fmu}", "--check"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
        timeout=120,
    )
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert "variable 'thrust_N' is not in its modelDescription.xml; its outputs: " in line
    assert "load_estimate_N, u" in line
    ok = subprocess.run(
        [sys.executable, "-m", "controller", "--law", f"fmu:{tmp_path / 'x.fmu'}", "--check"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
        timeout=120,
    )
    assert ok.returncode == 2  # the same FMU: still refused, not started


def _fault_node(library: Path, tmp_path: Path, fault: str) -> ControllerNode:
    fmu = c_fmu.pi_fmu(tmp_path / f"{fault}.fmu", library)
    table = {"start": {"fault": c_fmu.FAULTS[fault], "fault_after_steps": 3}}
    return ControllerNode(build_loop(f"fmu:{fmu}", CFG, gains=table), 1, period_s=T)


@pytest.mark.parametrize(
    ("fault", "reason", "says"),
    [
        ("nan", "InternalError", "output 'thrust_N' is nan after doStep"),
        ("error", "InternalError", "status 3 (error); the FMU logged: [Error] the PI law's integ"),
        ("discard", "InternalError", "fmi2DoStep failed with status 2 (discard)"),
        ("segfault", "InternalError", "its process ended (exit code -11, SIGSEGV)"),
        ("endless", "ComputeOverrun", "the budget is one period, 80 ms"),
    ],
)
def test_a_misbehaving_fmu_is_a_latched_dut_fault_and_the_node_lives(
    library: Path, tmp_path: Path, fault: str, reason: str, says: str
) -> None:
    node, peer = _fault_node(library, tmp_path, fault), Peer()
    try:
        node.on_frame(peer.setpoint(), 0.0)
        for k in range(3):
            _, on_fb = _step(node, peer, k, 199.5)
            assert _thrust(on_fb)["ThrustEnable"] == 1
        _, on_fb = _step(node, peer, 3, 199.5)
        assert _thrust(on_fb)["ThrustEnable"] == 0
        assert (node.state, node.reason) == ("Fault", reason)
        assert says in node.last_error
        node.on_frame(peer.setpoint(run=0), 4 * T)  # the operator releases and starts again:
        _step(node, peer, 4, 199.5)
        node.on_frame(peer.setpoint(run=1), 5 * T)
        _, on_fb = _step(node, peer, 5, 199.5)  # a fresh FMU (a fresh host after a crash)
        assert _thrust(on_fb)["ThrustEnable"] == 1
        assert node.state == "Running"
    finally:
        node.close()


def test_a_failed_step_names_the_fmi_call_and_what_the_fmu_logged(
    library: Path, tmp_path: Path
) -> None:
    fmu = c_fmu.pi_fmu(tmp_path / "error.fmu", library)
    law = FmuLaw(check_spec(f"fmu:{fmu}", {"start": {"fault": 2, "fault_after_steps": 1}}), PLANT)
    try:
        with pytest.raises(LawError, match=r"doStep at t = 0.08 s: fmi2DoStep failed") as caught:
            _drive(law, 3)
        assert not isinstance(caught.value, LawOverrunError)
        assert "integrator overflowed" in str(caught.value)
    finally:
        law.close()
    assert not math.isnan(_pi_thrusts(1)[0])
