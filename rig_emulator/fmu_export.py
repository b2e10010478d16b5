"""Export the emulated rig as a co-simulation FMU (FMI 2.0, pythonfmu).

``export_rig_fmu("lab", "rig.fmu")`` makes an FMU of the rig's plant, valves and sensors
(:class:`rig_emulator.fmu_slave.RigSlave` lists its variables) around which a user closes the
loop in their own tool; the rig file's text and the project's ``rig_emulator`` and ``protocol``
packages are embedded in it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from protocol.files import read_text, shipped_or_path
from protocol.fmu_build import build_fmu, check_out_path, model_identifier
from rig_emulator.params import RIGS_DIR, load_rig

_MODULE = '''"""Slave of the FMU of rig {source!r}, made by shield-hil."""

from rig_emulator.fmu_slave import RigSlave


class {identifier}(RigSlave):
    description = {description!r}
    RIG_SOURCE = {source!r}
    RIG_TOML = {text!r}
'''


@dataclass(frozen=True)
class ExportedRig:
    """What an export made: the FMU and its model identifier."""

    path: Path
    model_identifier: str


def export_rig_fmu(rig_name_or_file: str | Path, out_path: str | Path) -> ExportedRig:
    """Export rig ``rig_name_or_file`` (``lab``, ``machine``, ``lab-hydraulic``,
    ``machine-hydraulic`` or a rig file) as the FMU ``out_path``.

    :raises ConfigError: an unknown or invalid rig, an output path that is not ``*.fmu`` in an
        existing folder, pythonfmu missing (one line each; exit 2).
    """
    out = check_out_path(out_path)
    params = load_rig(str(rig_name_or_file))  # an invalid rig is refused here, not in a tool
    source = shipped_or_path(str(rig_name_or_file), RIGS_DIR, "rig")
    text = read_text(source, "rig")
    identifier = model_identifier("ShieldRig", params.name, text)
    description = (
        f"shield-hil emulated rig {params.name} ({source.name}): plant, valves and sensors; "
        "inputs thrust_pressure_setpoint_Pa, load_force_N, group_mask"
    )
    module = _MODULE.format(
        source=source.name, identifier=identifier, description=description, text=text
    )
    path = build_fmu(identifier, module, out, ("rig_emulator", "protocol"))
    return ExportedRig(path, identifier)
