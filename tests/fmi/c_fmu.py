"""Build the PI law of pi_law.c into an FMI 2.0 co-simulation FMU (test helper).

fmpy has no builder for an FMU from C sources, so this is it: the system's C compiler makes the
shared library against the standard headers in include/, and the FMU is a zip of
``modelDescription.xml`` and ``binaries/linux64/<modelIdentifier>.so``. The description can be
changed (variables renamed, a causality or type altered, no co-simulation) to make the FMUs the
model-description check must refuse.
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from xml.sax.saxutils import quoteattr

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "pi_law.c"
INCLUDE = HERE / "include"
MODEL_IDENTIFIER = "pi_law"
GUID = "{8c4e810f-3df3-4a00-8276-176fa3c9f000}"  # the one fmi2Instantiate accepts


@dataclass(frozen=True)
class Variable:
    name: str
    value_reference: int
    type: str  # Real | Integer
    causality: str
    variability: str
    start: float | int | None = None


VARIABLES: tuple[Variable, ...] = (
    Variable("position_m", 0, "Real", "input", "continuous", 0.0),
    Variable("velocity_m_per_s", 1, "Real", "input", "continuous", 0.0),
    Variable("reference_position_m", 2, "Real", "input", "continuous", 0.0),
    Variable("reference_velocity_m_per_s", 3, "Real", "input", "continuous", 0.0),
    Variable("reference_acceleration_m_per_s2", 4, "Real", "input", "continuous", 0.0),
    Variable("period_s", 5, "Real", "input", "continuous", 0.0),
    Variable("thrust_N", 6, "Real", "output", "discrete"),
    Variable("load_estimate_N", 7, "Real", "output", "discrete"),
    Variable("kp_N_per_m", 8, "Real", "parameter", "tunable", 1.0e8),
    Variable("ki_N_per_m_s", 9, "Real", "parameter", "tunable", 5.0e7),
    Variable("kff_N_s_per_m", 10, "Real", "parameter", "tunable", 5.0e7),
    Variable("fault", 0, "Integer", "parameter", "fixed", 0),
    Variable("fault_after_steps", 1, "Integer", "parameter", "fixed", 3),
)

#: what the fault parameter makes the FMU do after its good steps (pi_law.c)
FAULTS = {"nan": 1, "error": 2, "segfault": 3, "endless": 4, "discard": 5}


def compiler() -> str:
    """The system's C compiler (gcc, else cc)."""
    found = shutil.which("gcc") or shutil.which("cc")
    if found is None:
        raise RuntimeError("no C compiler (gcc or cc) on PATH: the C FMU test needs one")
    return found


def build_library(out_dir: Path) -> Path:
    """Compile pi_law.c into ``out_dir/pi_law.so``."""
    out = out_dir / f"{MODEL_IDENTIFIER}.so"
    subprocess.run(
        [compiler(), "-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Werror",
         f"-I{INCLUDE}", str(SOURCE), "-o", str(out), "-lm"],
        check=True,
        capture_output=True,
        text=True,
    )  # fmt: skip
    return out


def renamed(**names: str) -> tuple[Variable, ...]:
    """The variables with some renamed: ``renamed(position_m="x")``."""
    return tuple(replace(v, name=names.get(v.name, v.name)) for v in VARIABLES)


def changed(name: str, **fields: object) -> tuple[Variable, ...]:
    """The variables with one changed: ``changed("thrust_N", causality="local")``."""
    return tuple(replace(v, **fields) if v.name == name else v for v in VARIABLES)  # type: ignore[arg-type]


def model_description(
    variables: tuple[Variable, ...] = VARIABLES, *, cosimulation: bool = True
) -> str:
    """The PI law's FMI 2.0 modelDescription.xml (model exchange only if not ``cosimulation``)."""
    rows = []
    outputs = []
    for index, v in enumerate(variables, start=1):
        start = "" if v.start is None else f" start={quoteattr(repr(v.start))}"
        initial = ' initial="exact"' if v.causality == "parameter" else ""
        rows.append(
            f"    <ScalarVariable name={quoteattr(v.name)} valueReference="
            f'"{v.value_reference}" causality="{v.causality}" variability="{v.variability}"'
            f"{initial}>\n      <{v.type}{start}/>\n    </ScalarVariable>"
        )
        if v.causality == "output":
            outputs.append(f'      <Unknown index="{index}"/>')
    kind = (
        f'<CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
        'canHandleVariableCommunicationStepSize="true"/>'
        if cosimulation
        else f'<ModelExchange modelIdentifier="{MODEL_IDENTIFIER}"/>'
    )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="2.0" modelName="pi_law" guid="{GUID}" '
        'generationTool="shield-hil tests (gcc)" variableNamingConvention="flat" '
        'numberOfEventIndicators="0">\n'
        f"  {kind}\n"
        "  <ModelVariables>\n" + "\n".join(rows) + "\n  </ModelVariables>\n"
        "  <ModelStructure>\n    <Outputs>\n" + "\n".join(outputs) + "\n    </Outputs>\n"
        "  </ModelStructure>\n</fmiModelDescription>\n"
    )


def pi_fmu(
    path: Path,
    library: Path,
    *,
    variables: tuple[Variable, ...] = VARIABLES,
    cosimulation: bool = True,
    platform: str = "linux64",
) -> Path:
    """Zip the FMU: its description and ``binaries/<platform>/pi_law.so``."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as fmu:
        fmu.writestr(
            "modelDescription.xml", model_description(variables, cosimulation=cosimulation)
        )
        fmu.write(library, f"binaries/{platform}/{MODEL_IDENTIFIER}.so")
    return path
