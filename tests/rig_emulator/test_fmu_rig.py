"""The emulated rig exported as a co-simulation FMU (pythonfmu), loaded with fmpy and driven by
a recorded command sequence: its encoder follows the emulator's own plant count for count."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from protocol.errors import ConfigError
from rig_emulator import plant as rig_plant
from rig_emulator import sensors
from rig_emulator.fmu_export import export_rig_fmu
from rig_emulator.params import load_rig
from tests.controller import closed_loop

pytestmark = pytest.mark.xdist_group("fmu-rig")
T = 0.08
LOAD_N = 300e3


class RigFmu:
    """The rig FMU through fmpy's FMI 2.0 co-simulation API (what a user's tool does)."""

    def __init__(self, path: Path, tmp: Path, **parameters: float | int) -> None:
        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=extract(str(path), unzipdir=str(tmp)),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="rig",
        )
        self.fmu.instantiate()
        for name, value in parameters.items():
            if isinstance(value, int):
                self.fmu.setInteger([self.vr[name]], [value])
            else:
                self.fmu.setReal([self.vr[name]], [value])
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t_s = 0.0

    def step(self, pressure_Pa: float, load_N: float, group_mask: int | None = None) -> None:
        self.fmu.setReal(
            [self.vr["thrust_pressure_setpoint_Pa"], self.vr["load_force_N"]], [pressure_Pa, load_N]
        )
        if group_mask is not None:
            self.fmu.setInteger([self.vr["group_mask"]], [group_mask])
        self.fmu.doStep(currentCommunicationPoint=self.t_s, communicationStepSize=T)
        self.t_s += T

    def integer(self, name: str) -> int:
        return int(self.fmu.getInteger([self.vr[name]])[0])

    def real(self, name: str) -> float:
        return float(self.fmu.getReal([self.vr[name]])[0])

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture(scope="module")
def recorded() -> list[float]:
    """The thrust-valve set-points lugre-tuned commanded in a closed-loop exp1 on the lab rig."""
    return [out.pressure_Pa for out in closed_loop.run("lugre-tuned", closed_loop.EXP1).outputs]


@pytest.fixture(scope="module")
def lab_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_rig_fmu("lab", tmp_path_factory.mktemp("rig") / "rig.fmu").path


@pytest.fixture(scope="module")
def rig_fmus(lab_fmu: Path, tmp_path_factory: pytest.TempPathFactory):
    made = {"lab": lab_fmu}

    def get(rig: str) -> Path:
        if rig not in made:
            made[rig] = export_rig_fmu(rig, tmp_path_factory.mktemp("rig") / "rig.fmu").path
        return made[rig]

    return get


def _emulator_counts(rig: str, start_m: float, pressures: list[float]) -> list[int]:
    """The rig emulator's own plant under the same commands, one period each."""
    params = load_rig(rig)
    state = rig_plant.initial_state(params, start_m)
    counts = []
    for pressure in pressures:
        state = rig_plant.advance(
            params,
            state,
            thrust_pressure_setpoint_Pa=pressure,
            load_force_N=LOAD_N,
            group_mask=params.all_groups_mask,
            dt_s=T,
        )
        counts.append(sensors.encoder_count(params, state.position_m))
    return counts


@pytest.mark.parametrize(
    "rig_name", ["lab", pytest.param("lab-hydraulic", marks=pytest.mark.slow)]
)  # the compressible plant compiles its kernel on first use: seconds
def test_the_rig_fmu_follows_the_emulators_encoder_count_for_count(
    rig_fmus, recorded: list[float], tmp_path: Path, rig_name: str
) -> None:
    start_m = closed_loop.EXP1.start_m
    rig = RigFmu(rig_fmus(rig_name), tmp_path, start_position_m=start_m)
    try:
        assert rig.integer("encoder_count") == round(start_m / 5e-6)
        counts = []
        for pressure in recorded:
            rig.step(pressure, LOAD_N)
            counts.append(rig.integer("encoder_count"))
        assert rig.real("encoder_position_m") == counts[-1] * 5e-6
        assert 0.0 < rig.real("thrust_pressure_Pa") < 31.5e6
        assert rig.real("load_pressure_Pa") > 0.0
    finally:
        rig.close()
    want = _emulator_counts(rig_name, start_m, recorded)
    assert len(counts) == len(want) == 751
    assert max(abs(a - b) for a, b in zip(counts, want, strict=True)) <= 1
    assert counts[-1] - counts[0] > 1000  # it moved: 60 s at 0.33-1 mm/s is thousands of counts


def test_the_rig_fmu_refuses_an_input_it_cannot_apply(lab_fmu: Path, tmp_path: Path) -> None:
    rig = RigFmu(lab_fmu, tmp_path)
    try:
        rig.step(10e6, LOAD_N)
        with pytest.raises(FMICallException, match="fmi2DoStep failed with status 2"):
            rig.step(10e6, LOAD_N, group_mask=2)  # the lab rig has one group
        with pytest.raises(FMICallException, match="fmi2DoStep failed"):
            rig.step(math.nan, LOAD_N, group_mask=1)
    finally:
        rig.close()


@pytest.mark.parametrize(
    ("rig", "out", "says"),
    [
        ("attic", "rig.fmu", "attic"),
        ("lab", "rig.zip", "an FMU's file name ends in .fmu"),
        ("lab", "no/such/rig.fmu", "no such folder"),
    ],
)
def test_a_bad_rig_export_is_one_line_and_writes_nothing(
    tmp_path: Path, rig: str, out: str, says: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        export_rig_fmu(rig, tmp_path / out)
    assert says in str(caught.value)
    assert list(tmp_path.iterdir()) == []
