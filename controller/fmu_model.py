"""A controller FMU's interface: the ``[fmu]`` table and the check of its model description.

A controller given as ``fmu:PATH.fmu`` is a co-simulation FMU (FMI 2.0, or 3.0) that is stepped
once per control period with what a law gets and gives the thrust (:mod:`controller.fmu_law`
steps it). This module reads no native code: it maps the law's inputs and outputs (*roles*) to
the FMU's variables and checks ``modelDescription.xml`` against that mapping, so that a wrong FMU
is one :class:`~protocol.errors.ConfigError` line naming the variable (exit 2) before anything of
it runs.

The roles and their default variable names (SI; the FMU's value = SI value x ``scale``)::

    inputs   position_m                        measured (encoder) position x_k
             velocity_m_per_s                  velocity estimate v_k (the loop's estimator)
             reference_position_m              x_d(t_k)
             reference_velocity_m_per_s        v_d(t_k)
             reference_acceleration_m_per_s2   a_d(t_k)
             period_s                          time since the previous step (0 at a run's first)
    outputs  thrust_N                          the thrust command (required)
             speed_error_m_per_s, load_estimate_N, friction_estimate_N, bristle_estimate_m,
             j1_estimate_N_per_m, j2_estimate_N_s_per_m   (Real), adaptation_frozen (Boolean),
             saturation (Integer: 0 None, 1 Lower, 2 Upper): diagnostics, read when present

The datasheet's ``[fmu]`` table (or ``--gains FILE`` for an ``fmu:`` controller) changes them::

    [fmu]
    velocity = "finite-difference"   # the loop's velocity estimator, as in [laws.*]
    [fmu.inputs]                     # role = "variable" ("" leaves the input unconnected)
    position_m = "x"
    [fmu.outputs]
    thrust_N = "F"
    [fmu.scale]                      # role = factor: FMU value = SI value x factor
    position_m = 1000.0              # the FMU reads millimetres
    [fmu.start]                      # parameter = start value (set before initialisation)
    Kp = 2.0e8

Every input role must find its variable (causality input, a real type) unless the table leaves
it unconnected; ``thrust_N`` must find an output; a diagnostics output named in the table must
exist, one of the default name is read when the FMU has it.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError
from protocol.tables import short

#: The prefix of a controller spec that names an FMU: ``fmu:PATH.fmu``.
FMU_PREFIX = "fmu:"

INPUT_ROLES: tuple[str, ...] = (
    "position_m",
    "velocity_m_per_s",
    "reference_position_m",
    "reference_velocity_m_per_s",
    "reference_acceleration_m_per_s2",
    "period_s",
)
THRUST_ROLE = "thrust_N"
#: diagnostics outputs: role -> kind of value ("real", "integer", "boolean")
DIAGNOSTIC_ROLES: dict[str, str] = {
    "speed_error_m_per_s": "real",
    "load_estimate_N": "real",
    "friction_estimate_N": "real",
    "bristle_estimate_m": "real",
    "j1_estimate_N_per_m": "real",
    "j2_estimate_N_s_per_m": "real",
    "adaptation_frozen": "boolean",
    "saturation": "integer",
}
OUTPUT_ROLES: tuple[str, ...] = (THRUST_ROLE, *DIAGNOSTIC_ROLES)
#: the ``saturation`` output's values
SATURATION_CODES: tuple[str, ...] = ("None", "Lower", "Upper")
TABLE_KEYS = ("velocity", "inputs", "outputs", "scale", "start")

#: FMI type names of each kind of value (FMI 2.0 and 3.0)
_TYPES: dict[str, tuple[str, ...]] = {
    "real": ("Real", "Float64", "Float32"),
    "integer": (
        "Integer",
        "Int8",
        "UInt8",
        "Int16",
        "UInt16",
        "Int32",
        "UInt32",
        "Int64",
        "UInt64",
    ),
    "boolean": ("Boolean",),
    "string": ("String",),
}
#: the binary folder of this machine's platform in an FMI 2.0 / 3.0 FMU
_BINARY_DIRS = {"2.0": "binaries/linux64", "3.0": "binaries/x86_64-linux"}


def fmu_path(spec: str) -> Path:
    """The path of ``fmu:PATH``; :class:`ConfigError` when it names no file."""
    path = Path(spec[len(FMU_PREFIX) :])
    if not spec.startswith(FMU_PREFIX) or not str(path) or str(path) == ".":
        raise ConfigError(f"--law {short(spec, 160)}: expected fmu:PATH.fmu")
    if not path.is_file():
        raise ConfigError(f"--law {short(spec, 160)}: no such file {str(path)!r}")
    return path


@dataclass(frozen=True)
class Port:
    """One connected role: the FMU variable, its value reference, kind and scale."""

    role: str
    name: str
    value_reference: int
    kind: str  # "real" | "integer" | "boolean"
    fmi_type: str  # the FMI type name (Real, Float64, Int32, ...)
    scale: float = 1.0


@dataclass(frozen=True)
class Start:
    """A start value of a parameter, set before the FMU's initialisation."""

    name: str
    value_reference: int
    fmi_type: str
    value: float | int | bool | str


@dataclass(frozen=True)
class FmuInterface:
    """What the check found: the FMU's identity and the connected inputs, outputs and starts."""

    path: Path
    fmi_version: str  # "2.0" | "3.0"
    model_name: str
    model_identifier: str
    guid: str
    generation_tool: str
    inputs: tuple[Port, ...]
    thrust: Port
    diagnostics: tuple[Port, ...]
    starts: tuple[Start, ...] = field(default=())

    def summary(self) -> dict[str, Any]:
        """The interface as plain values (a run's trace records it)."""
        return {
            "path": str(self.path),
            "fmi_version": self.fmi_version,
            "model_name": self.model_name,
            "generation_tool": self.generation_tool,
            "guid": self.guid,
            "inputs": {p.role: p.name for p in self.inputs},
            "outputs": {p.role: p.name for p in (self.thrust, *self.diagnostics)},
            "scale": {p.role: p.scale for p in (*self.inputs, self.thrust, *self.diagnostics)},
            "start": {s.name: s.value for s in self.starts},
        }


@dataclass(frozen=True)
class FmuTable:
    """The ``[fmu]`` table, checked: the variable of each role, the scales and start values."""

    inputs: Mapping[str, str]  # role -> variable ("" unconnected)
    outputs: Mapping[str, str]  # role -> variable
    explicit_outputs: frozenset[str]  # roles the table named (so they must exist)
    scale: Mapping[str, float]
    start: Mapping[str, Any]


def _table(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a table, got {short(value)}")
    return dict(value)


def parse_table(table: Mapping[str, Any], where: str = "[fmu]") -> FmuTable:
    """The checked ``[fmu]`` table (its ``velocity`` key is the loop's, not checked here).

    :raises ConfigError: an unknown key or role, a name that is not a string, a bad scale.
    """
    unknown = sorted(set(table) - set(TABLE_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; valid: {', '.join(TABLE_KEYS)}")
    inputs = _table(table.get("inputs"), f"{where}.inputs")
    outputs = _table(table.get("outputs"), f"{where}.outputs")
    scale = _table(table.get("scale"), f"{where}.scale")
    start = _table(table.get("start"), f"{where}.start")
    for section, given, roles in (
        ("inputs", inputs, INPUT_ROLES),
        ("outputs", outputs, OUTPUT_ROLES),
        ("scale", scale, (*INPUT_ROLES, *OUTPUT_ROLES)),
    ):
        bad = sorted(set(given) - set(roles))
        if bad:
            raise ConfigError(
                f"{where}.{section}: unknown role {bad[0]!r}; valid: {', '.join(roles)}"
            )
    for section, given in (("inputs", inputs), ("outputs", outputs)):
        for role, name in given.items():
            if not isinstance(name, str):
                raise ConfigError(
                    f"{where}.{section}.{role}: expected a variable name (a string), "
                    f"got {short(name)}"
                )
    if outputs.get(THRUST_ROLE) == "":
        raise ConfigError(f"{where}.outputs.{THRUST_ROLE}: the thrust output cannot be unconnected")
    factors: dict[str, float] = {}
    for role, factor in scale.items():
        if (
            isinstance(factor, bool)
            or not isinstance(factor, int | float)
            or not math.isfinite(factor)
            or factor == 0
        ):
            raise ConfigError(
                f"{where}.scale.{role}: {short(factor)} must be a finite non-zero number "
                "(FMU value = SI value x scale)"
            )
        factors[role] = float(factor)
    for name, value in start.items():
        if not isinstance(value, bool | int | float | str):
            raise ConfigError(
                f"{where}.start.{name}: {short(value)} must be a number, boolean or string"
            )
    return FmuTable(
        inputs={role: inputs.get(role, role) for role in INPUT_ROLES},
        outputs={role: outputs.get(role, role) for role in OUTPUT_ROLES},
        explicit_outputs=frozenset(r for r, n in outputs.items() if n),
        scale=factors,
        start=start,
    )


def _kind(fmi_type: str) -> str | None:
    for kind, names in _TYPES.items():
        if fmi_type in names:
            return kind
    return None


def _read(path: Path, what: str) -> Any:
    try:
        from fmpy import read_model_description
    except ImportError:
        raise ConfigError(
            f"{what}: an FMU controller needs fmpy: pip install 'shield-hil[fmi]'"
        ) from None
    if not zipfile.is_zipfile(path):
        raise ConfigError(f"{what}: {str(path)!r} is not an FMU (not a zip archive)")
    try:
        return read_model_description(str(path), validate=False)
    except Exception as err:  # fmpy raises plain exceptions for a broken description
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"{what}: cannot read its modelDescription.xml: {text[:200]}") from None


def _port(
    md_vars: Mapping[str, Any],
    role: str,
    name: str,
    causality: str,
    kind: str,
    scale: float,
    what: str,
) -> Port:
    var = md_vars.get(name)
    label = f"variable {name!r}" + ("" if name == role else f" (role {role})")
    if var is None:
        have = sorted(n for n, v in md_vars.items() if v.causality == causality)
        hint = f"; or map it in [fmu.{causality}s]" + (
            f" (or {role} = '' to leave it unconnected)" if causality == "input" else ""
        )
        raise ConfigError(
            f"{what}: {label} is not in its modelDescription.xml; its {causality}s: "
            f"{', '.join(have) or 'none'}{hint}"
        )
    if var.causality != causality:
        raise ConfigError(
            f"{what}: {label} has causality {var.causality!r}, expected {causality!r}"
        )
    if _kind(var.type) != kind:
        raise ConfigError(
            f"{what}: {label} is of type {var.type}, expected {' or '.join(_TYPES[kind])}"
        )
    if getattr(var, "dimensions", None):
        raise ConfigError(f"{what}: {label} is an array; a scalar is expected")
    return Port(role, name, int(var.valueReference), kind, str(var.type), scale)


def _start(md_vars: Mapping[str, Any], name: str, value: Any, what: str) -> Start:
    var = md_vars.get(name)
    if var is None:
        have = sorted(n for n, v in md_vars.items() if v.causality == "parameter")
        raise ConfigError(
            f"{what}: [fmu.start] {name!r} is not a variable of the FMU; its parameters: "
            f"{', '.join(have) or 'none'}"
        )
    if var.causality != "parameter" or var.variability not in ("fixed", "tunable"):
        raise ConfigError(
            f"{what}: [fmu.start] {name!r} has causality {var.causality!r} and variability "
            f"{var.variability!r}; only a fixed or tunable parameter takes a start value"
        )
    kind = _kind(var.type)
    ok = {
        "real": isinstance(value, int | float) and not isinstance(value, bool),
        "integer": isinstance(value, int) and not isinstance(value, bool),
        "boolean": isinstance(value, bool),
        "string": isinstance(value, str),
    }.get(kind or "", False)
    if not ok:
        raise ConfigError(
            f"{what}: [fmu.start] {name} = {short(value)} does not fit its type {var.type}"
        )
    if kind == "real" and not math.isfinite(value):
        raise ConfigError(f"{what}: [fmu.start] {name} = {value!r} must be finite")
    return Start(name, int(var.valueReference), str(var.type), value)


def check_fmu(path: Path, table: FmuTable, what: str) -> FmuInterface:
    """Check the FMU at ``path`` against ``table``: FMI version, co-simulation, this platform's
    binary, every mapped variable (present, causality, type) and every start value.

    :param what: how messages name the FMU (e.g. ``"--law 'fmu:law.fmu'"``).
    :raises ConfigError: one line naming what does not fit.
    """
    md = _read(path, what)
    version = str(md.fmiVersion)
    if version not in _BINARY_DIRS:
        raise ConfigError(
            f"{what}: FMI version {version} is not supported; valid: {', '.join(_BINARY_DIRS)}"
        )
    cs = md.coSimulation
    if cs is None:
        kinds = "model exchange" if md.modelExchange is not None else "no interface"
        raise ConfigError(
            f"{what}: has no co-simulation interface ({kinds}); export it for co-simulation "
            "(model exchange is not supported)"
        )
    identifier = str(cs.modelIdentifier)
    binary = f"{_BINARY_DIRS[version]}/{identifier}.so"
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
    if binary not in names:
        have = sorted(
            {n.split("/")[1] for n in names if n.startswith("binaries/") and "/" in n[9:]}
        )
        raise ConfigError(
            f"{what}: has no binary {binary} for this platform (it has: "
            f"{', '.join(have) or 'none'}; an FMU of C sources only is not compiled here)"
        )
    md_vars = {v.name: v for v in md.modelVariables}
    inputs = tuple(
        _port(md_vars, role, name, "input", "real", table.scale.get(role, 1.0), what)
        for role, name in table.inputs.items()
        if name
    )
    thrust = _port(
        md_vars,
        THRUST_ROLE,
        table.outputs[THRUST_ROLE],
        "output",
        "real",
        table.scale.get(THRUST_ROLE, 1.0),
        what,
    )
    diagnostics = tuple(
        _port(md_vars, role, name, "output", kind, table.scale.get(role, 1.0), what)
        for role, kind in DIAGNOSTIC_ROLES.items()
        if (name := table.outputs[role]) and (role in table.explicit_outputs or name in md_vars)
    )
    starts = tuple(_start(md_vars, n, v, what) for n, v in table.start.items())
    guid = md.guid if version == "2.0" else md.instantiationToken
    return FmuInterface(
        path=path,
        fmi_version=version,
        model_name=str(md.modelName),
        model_identifier=identifier,
        guid=str(guid),
        generation_tool=str(md.generationTool or ""),
        inputs=inputs,
        thrust=thrust,
        diagnostics=diagnostics,
        starts=starts,
    )


def check_spec(spec: str, table: Mapping[str, Any]) -> FmuInterface:
    """The interface of controller ``fmu:PATH`` with its ``[fmu]`` table (``velocity`` aside).

    :raises ConfigError: as :func:`parse_table` and :func:`check_fmu`.
    """
    path = fmu_path(spec)
    rest = {k: v for k, v in table.items() if k != "velocity"}
    return check_fmu(path, parse_table(rest), f"--law {short(spec, 160)}")
