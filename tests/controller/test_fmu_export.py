"""The project's own laws exported as FMUs (pythonfmu) and run back as ``fmu:PATH.fmu``: the
exported ``lugre-tuned`` gives the native law's commands step for step, in the law host and in
this interpreter (pythonfmu's native slave runs its Python in the process that loads it)."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from controller.config import load_config
from controller.fmu_export import ExportedLaw, export_law_fmu
from controller.fmu_law import FmuLaw
from controller.fmu_model import check_spec
from controller.registry import build_loop
from protocol.errors import ConfigError
from tests.controller import closed_loop

pytestmark = pytest.mark.xdist_group("fmu-export")
CFG = load_config("lab")
USER = "tests.controller.user_law_example:FeedForwardPI"


@pytest.fixture(scope="module")
def lugre_tuned(tmp_path_factory: pytest.TempPathFactory) -> ExportedLaw:
    return export_law_fmu("lugre-tuned", "lab", tmp_path_factory.mktemp("law") / "law.fmu")


@pytest.fixture(scope="module")
def native() -> closed_loop.Trace:
    return closed_loop.run("lugre-tuned", closed_loop.EXP1)


def test_the_export_is_a_co_simulation_fmu_with_the_default_names(
    lugre_tuned: ExportedLaw,
) -> None:
    assert lugre_tuned.path.is_file()
    assert lugre_tuned.fmu_table == {"velocity": "finite-difference"}  # lugre-tuned's estimator
    itf = check_spec(f"fmu:{lugre_tuned.path}", {})  # no mapping needed
    assert itf.fmi_version == "2.0"
    assert itf.model_identifier == lugre_tuned.model_identifier
    assert {p.role for p in itf.diagnostics} >= {"load_estimate_N", "saturation"}
    with zipfile.ZipFile(lugre_tuned.path) as fmu:
        names = set(fmu.namelist())
    assert f"binaries/linux64/{lugre_tuned.model_identifier}.so" in names
    assert {"resources/controller/lugre.py", "resources/protocol/errors.py"} <= names


def test_the_exported_lugre_tuned_gives_the_native_commands_in_closed_loop(
    lugre_tuned: ExportedLaw, native: closed_loop.Trace
) -> None:
    loop = build_loop(f"fmu:{lugre_tuned.path}", CFG, gains=dict(lugre_tuned.fmu_table))
    try:
        fmu = closed_loop.run("fmu", closed_loop.EXP1, loop=loop)
    finally:
        loop.law.close()
    assert len(fmu.outputs) == len(native.outputs) == 751
    assert [o.thrust_N for o in fmu.outputs] == [o.thrust_N for o in native.outputs]  # identical
    assert [o.pressure_Pa for o in fmu.outputs] == [o.pressure_Pa for o in native.outputs]
    assert [o.command for o in fmu.outputs] == [o.command for o in native.outputs]  # diagnostics
    assert fmu.settle_time_s == native.settle_time_s
    assert fmu.final_error_m == native.final_error_m


def test_fmpy_loads_the_pythonfmu_fmu_in_this_interpreter(
    lugre_tuned: ExportedLaw, native: closed_loop.Trace
) -> None:
    """Not in the law host: this process loads the FMU's native slave, which runs the law in
    this very interpreter; driven by the native run's recorded measurements it answers alike."""
    law = FmuLaw(check_spec(f"fmu:{lugre_tuned.path}", {}), CFG.plant_spec())
    try:
        first = native.outputs[0]
        state = law.initial_state(first.measurement, first.reference)
        for out in native.outputs[:200]:
            state, command = law.step(state, out.measurement, out.reference)
            assert command == out.command
        # a second run on the same instance: reset, a fresh law state
        state = law.initial_state(first.measurement, first.reference)
        _, command = law.step(state, first.measurement, first.reference)
        assert command == first.command
    finally:
        law.close()


def test_a_users_module_class_exports_with_its_gains(tmp_path: Path) -> None:
    gains = {"kp": 6e7, "ki": 2e7}
    exported = export_law_fmu(USER, "lab", tmp_path / "user.fmu", gains=gains)
    native = closed_loop.run(USER, closed_loop.EXP2, gains=gains)
    loop = build_loop(f"fmu:{exported.path}", CFG, gains=dict(exported.fmu_table))
    try:
        fmu = closed_loop.run("fmu", closed_loop.EXP2, loop=loop)
    finally:
        loop.law.close()
    assert [o.command for o in fmu.outputs] == [o.command for o in native.outputs]
    default = closed_loop.run(USER, closed_loop.EXP2)  # the gains are the FMU's, not the default
    assert [o.thrust_N for o in default.outputs] != [o.thrust_N for o in fmu.outputs]


@pytest.mark.parametrize(
    ("spec", "datasheet", "out", "gains", "says"),
    [
        ("lugre-tuned", "lab", "law.zip", None, "an FMU's file name ends in .fmu"),
        ("lugre-tuned", "lab", "no/such/law.fmu", None, "no such folder"),
        ("lugre-tuned", "attic", "law.fmu", None, "attic"),
        ("lugre-fancy", "lab", "law.fmu", None, "lugre-fancy"),
        ("lugre-tuned", "lab", "law.fmu", {"k1_per_s": "fast"}, "law 'lugre-tuned' on"),
        ("fmu:law.fmu", "lab", "law.fmu", None, "is an FMU already"),
    ],
)
def test_a_bad_export_is_one_line_and_writes_nothing(
    tmp_path: Path, spec: str, datasheet: str, out: str, gains: dict | None, says: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        export_law_fmu(spec, datasheet, tmp_path / out, gains=gains)
    assert says in str(caught.value)
    assert "\n" not in str(caught.value)
    assert list(tmp_path.iterdir()) == []
