"""The cells of a campaign: its matrix expanded into self-contained run specifications.

A :class:`CellSpec` carries everything a Dask worker on another machine needs to run the cell
as one ordinary ``bench run``: the resolved scenario (campaign faults merged in), the perturbed
rig file as text when the plant is perturbed, the controller, bus, mode and seed. Monte-Carlo
plants are drawn here, on the client, from a generator seeded by the campaign's ``draw_seed``
and the perturbation's name, so a campaign is reproducible and every controller, scenario and
seed meets the same plants.
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from bench.campaign_file import Campaign, Perturbation
from bench.scenario import Scenario, load_scenario, with_faults
from protocol.errors import ConfigError

SHIPPED_RIGS = ("lab", "machine")


@dataclass(frozen=True)
class CellSpec:
    """One cell: one ordinary ``bench run``. Picklable; sent to a worker as is."""

    cell_id: str
    scenario: Scenario
    controller: str
    seed: int
    perturb: str
    draw: int | None
    factors: tuple[tuple[str, float], ...]
    bus: str
    mode: str
    rrd: bool
    timeout_s: float
    rig_toml: str | None = None  # the perturbed (or a path scenario's) rig file, as text

    @property
    def fingerprint(self) -> str:
        """Changes whenever anything that decides the run changes (for ``--resume``)."""
        doc = [
            self.scenario.to_toml(),
            self.rig_toml,
            self.controller,
            self.seed,
            self.bus,
            self.mode,
            self.rrd,
            list(self.factors),
        ]
        return hashlib.sha256(json.dumps(doc).encode()).hexdigest()[:16]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)


def _rig_path(scenario: Scenario) -> Path | None:
    """The file of a scenario's rig when it is a path (relative to the scenario file)."""
    if scenario.rig in SHIPPED_RIGS:
        return None
    candidate = Path(scenario.rig)
    if not candidate.is_absolute() and scenario.source:
        candidate = Path(scenario.source).parent / candidate
    return candidate


def rig_document(scenario: Scenario) -> tuple[dict[str, Any], str]:
    """The rig file of ``scenario`` as a TOML document, and where it came from."""
    from rig_emulator.params import RIGS_DIR

    path = _rig_path(scenario) or RIGS_DIR / f"{scenario.rig}.toml"
    try:
        return tomllib.loads(path.read_text(encoding="utf-8")), str(path)
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(
            f"scenario {scenario.name}: rig {scenario.rig!r}: cannot read {path}: {err}"
        ) from err


def rig_keys(rig_doc: Mapping[str, Any]) -> list[str]:
    """The dotted keys of numeric values that a factor may scale."""
    return [
        f"{section}.{key}"
        for section, table in rig_doc.items()
        if isinstance(table, dict)
        for key, value in table.items()
        if isinstance(value, int | float) and not isinstance(value, bool)
    ]


def apply_factors(rig_doc: Mapping[str, Any], factors: Mapping[str, float]) -> dict[str, Any]:
    """A new rig document with each ``section.key`` value multiplied by its factor.

    :raises ConfigError: an unknown or non-numeric key; the message lists the valid keys.
    """
    valid = rig_keys(rig_doc)
    out = {
        section: dict(table) if isinstance(table, dict) else table
        for section, table in rig_doc.items()
    }
    for key, factor in factors.items():
        if key not in valid:
            raise ConfigError(f"{key}: not a numeric key of the rig file; valid: {valid}")
        section, name = key.split(".")
        out[section][name] = out[section][name] * factor
    return out


def dump_rig(rig_doc: Mapping[str, Any]) -> str:
    """The rig document as TOML (tables of numbers, strings, booleans and lists of them)."""
    lines: list[str] = []
    for section, table in rig_doc.items():
        lines += [
            "" if lines else "# rig file of a campaign cell (factors applied)",
            f"[{section}]",
        ]
        lines += [f"{key} = {_toml(value)}" for key, value in table.items()]
    return "\n".join(lines) + "\n"


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def draw_plants(perturbation: Perturbation, draw_seed: int) -> list[dict[str, float]]:
    """The factors of every plant of ``perturbation``: one dict, or one per Monte-Carlo draw.

    Draw ``i`` takes each ranged factor uniformly from ``[lo, hi]``, in the order of the file,
    from ``numpy.random.default_rng([draw_seed, crc32(name)])``: the same campaign file gives the
    same plants on every machine.
    """
    if perturbation.draws is None:
        return [dict(perturbation.factors)]
    rng = np.random.default_rng([draw_seed, zlib.crc32(perturbation.name.encode())])
    plants = []
    for _ in range(perturbation.draws):
        drawn = {key: float(rng.uniform(lo, hi)) for key, (lo, hi) in perturbation.ranges.items()}
        plants.append({**perturbation.factors, **drawn})
    return plants


def _scenario_supports_perturb() -> bool:
    """True once scenarios carry ``[rig.perturb]`` themselves (the runner then applies it)."""
    return "rig_perturb" in {f.name for f in fields(Scenario)}


def _cell_scenario(
    scenario: Scenario,
    campaign: Campaign,
    factors: Mapping[str, float],
    rig_doc: dict[str, Any],
    index: int,
) -> tuple[Scenario, str | None]:
    """The scenario a cell runs, and the rig file text the worker must write next to it."""
    cell = with_faults(scenario, campaign.faults) if campaign.faults else scenario
    if _scenario_supports_perturb() and _rig_path(scenario) is None:
        return replace(cell, rig_perturb=dict(factors)), None  # type: ignore[call-arg]
    if not factors and _rig_path(scenario) is None:
        return cell, None
    try:
        rig_text = dump_rig(apply_factors(rig_doc, factors))
        from rig_emulator.params import parse_rig

        parse_rig(rig_text, f"rig of {scenario.name}")
    except ConfigError as err:
        raise campaign.error(
            "name", f"on the rig of {scenario.name}: {err}", index, f"perturb[{index}]"
        ) from err
    # the controller keeps the nominal datasheet of the rig family: it must not see the plant
    controller_rig = scenario.controller_rig or (
        scenario.rig if scenario.rig in SHIPPED_RIGS else None
    )
    return replace(cell, controller_rig=controller_rig), rig_text


def expand(campaign: Campaign, cell_timeout_s: float | None = None) -> list[CellSpec]:
    """Every cell of ``campaign``, in matrix order (scenario, controller, plant, seed).

    :raises ConfigError: an unknown scenario, a factor on a key the scenario's rig lacks, or a
        plant out of the rig's valid ranges; the message names the campaign key and line.
    """
    scenarios: list[tuple[Scenario, dict[str, Any]]] = []
    for i, name in enumerate(campaign.scenarios):
        ref = name if not name.endswith(".toml") else str(campaign.base_dir / name)
        try:
            scenario = load_scenario(ref)
        except ConfigError as err:
            raise campaign.error("scenarios", str(err), label=f"scenarios[{i}]") from err
        if any(s.name == scenario.name for s, _ in scenarios):
            raise campaign.error(
                "scenarios",
                f"{name!r}: a second scenario named {scenario.name!r}",
                label=f"scenarios[{i}]",
            )
        rig_doc, rig_source = rig_document(scenario)
        for p_index, p in enumerate(campaign.perturbations):
            for key in (*p.factors, *p.ranges):
                if key not in rig_keys(rig_doc):
                    raise campaign.error(
                        key,
                        f"not a numeric key of the rig file {rig_source} "
                        f"of scenario {scenario.name}; valid: "
                        f"{rig_keys(rig_doc)}",
                        p_index,
                        f"perturb[{p_index}].{key}",
                    )
        scenarios.append((scenario, rig_doc))
    timeout_s = cell_timeout_s if cell_timeout_s is not None else campaign.cell_timeout_s
    plants = [
        (i, p, draw, factors)
        for i, p in enumerate(campaign.perturbations)
        for draw, factors in enumerate(draw_plants(p, campaign.draw_seed))
    ]
    cells = []
    for scenario, rig_doc in scenarios:
        variants = [
            (
                p,
                draw if p.draws is not None else None,
                factors,
                _cell_scenario(scenario, campaign, factors, rig_doc, i),
            )
            for i, p, draw, factors in plants
        ]
        for controller in campaign.controllers:
            for p, draw, factors, (cell_scenario, rig_text) in variants:
                width = len(str((p.draws or 1) - 1))
                label = p.name if draw is None else f"{p.name}-{draw:0{width}d}"
                for seed in campaign.seeds:
                    cells.append(
                        CellSpec(
                            cell_id=_slug(f"{scenario.name}__{controller}__{label}__seed{seed}"),
                            scenario=cell_scenario,
                            controller=controller,
                            seed=seed,
                            perturb=p.name,
                            draw=draw,
                            factors=tuple(factors.items()),
                            bus=campaign.bus,
                            mode=campaign.mode,
                            rrd=campaign.rrd,
                            timeout_s=timeout_s,
                            rig_toml=rig_text,
                        )
                    )
    return cells
