"""Export one of the project's laws as a co-simulation FMU (FMI 2.0, pythonfmu).

``export_law_fmu("lugre-tuned", "lab", "law.fmu")`` makes an FMU whose slave
(:class:`controller.fmu_slave.LawSlave`) builds the law from the datasheet's text and table
embedded in it, with the project's ``controller`` and ``protocol`` packages embedded too. Its
variables carry the default names of :mod:`controller.fmu_model`, so it runs here as
``--law fmu:law.fmu`` with no mapping; the loop's velocity estimator is not inside it, so the
datasheet that runs it names the same one in ``[fmu] velocity`` (:attr:`ExportedLaw.fmu_table`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.config import load_config
from controller.fmu_model import FMU_PREFIX
from controller.fmu_slave import law_table, make_law
from protocol.errors import ConfigError
from protocol.files import read_text
from protocol.fmu_build import build_fmu, check_out_path, model_identifier

_MODULE = '''"""Slave of the FMU of law {spec!r} on datasheet {source!r}, made by shield-hil."""

from controller.fmu_slave import LawSlave


class {identifier}(LawSlave):
    description = {description!r}
    SPEC = {spec!r}
    DATASHEET_SOURCE = {source!r}
    DATASHEET_TOML = {text!r}
    TABLE_JSON = {table!r}
'''


@dataclass(frozen=True)
class ExportedLaw:
    """What an export made: the FMU, its model identifier and the ``[fmu]`` table that runs it
    as the native law runs (the same velocity estimator)."""

    path: Path
    model_identifier: str
    fmu_table: Mapping[str, Any]


def export_law_fmu(
    controller_spec: str,
    datasheet: str | Path,
    out_path: str | Path,
    *,
    gains: Mapping[str, Any] | None = None,
) -> ExportedLaw:
    """Export law ``controller_spec`` (a built-in name or ``module:Class``) on ``datasheet``
    (``lab``, ``machine`` or a controller config file) as the FMU ``out_path``.

    :param gains: replaces the datasheet's ``[laws.<spec>]`` table (``--gains FILE``).
    :raises ConfigError: an unknown law or datasheet, bad gains, an output path that is not
        ``*.fmu`` in an existing folder, pythonfmu missing (one line each; exit 2).
    """
    if controller_spec.startswith(FMU_PREFIX):
        raise ConfigError(f"--controller {controller_spec!r}: is an FMU already")
    out = check_out_path(out_path)
    config = load_config(datasheet)
    source = Path(config.source)
    text = read_text(source, "--datasheet")
    table = law_table(controller_spec, config, gains)
    make_law(controller_spec, config, table)  # a bad law or table is refused here, not in a tool
    try:
        table_json = json.dumps(table)
    except (TypeError, ValueError) as err:
        raise ConfigError(
            f"law {controller_spec!r}: its table is not plain values: {err}"
        ) from None
    identifier = model_identifier("ShieldLaw", controller_spec, text + table_json)
    velocity = table.get("velocity")
    description = (
        f"shield-hil law {controller_spec} on datasheet {config.name} (period "
        f"{config.period_s:g} s); the loop's velocity estimator: {velocity or 'default'}"
    )
    module = _MODULE.format(
        spec=controller_spec,
        source=source.name,
        identifier=identifier,
        description=description,
        text=text,
        table=table_json,
    )
    path = build_fmu(identifier, module, out, ("controller", "protocol"))
    fmu_table: dict[str, Any] = {} if velocity is None else {"velocity": velocity}
    return ExportedLaw(path, identifier, fmu_table)
