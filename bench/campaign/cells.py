"""The cells of a campaign: its matrix expanded into self-contained run specifications.

A :class:`CellSpec` carries everything a Dask worker on another machine needs to run the cell
as one ordinary ``bench run``: the resolved scenario (campaign faults merged in), the perturbed
plant's factors in its ``[rig.perturb]`` table, a user's rig file as text, the controller, bus,
mode and seed. Monte-Carlo
plants are drawn here, on the client, from a generator seeded by the campaign's ``draw_seed``
and the perturbation's name, so a campaign is reproducible and every controller, scenario and
seed meets the same plants.
"""

from __future__ import annotations

import hashlib
import json
import re
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from bench.campaign.file import Campaign, Perturbation
from bench.scenario.load import Scenario, load_scenario, with_faults
from bench.scenario.node_inputs import (
    check_rig_text,
    configs_dir,
    controller_datasheet,
    rig_document,
    rig_is_shipped,
    rig_source,
)
from bench.scenario.perturb import apply_factors, perturbable_keys, rig_to_toml
from protocol.errors import ConfigError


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
    #: ``all``: the run records its rerun file; ``failed``/``none``: it does not (the campaign
    #: rebuilds the evidence of the worst and failed cells afterwards, ``failed`` only)
    rrd: str
    timeout_s: float
    #: files the scenario names by relative path (a user's rig file, a controller datasheet),
    #: written next to it
    files: tuple[tuple[str, str], ...] = ()
    #: the client's package version and DBC hash: a worker with others refuses the cell
    expect: dict[str, str] = field(default_factory=dict, compare=False)

    @property
    def records_rrd(self) -> bool:
        return self.rrd == "all"

    @property
    def fingerprint(self) -> str:
        """Changes whenever anything that decides the run changes (for ``--resume``)."""
        doc = [
            self.scenario.to_toml(),
            list(self.files),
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


def draw_plants(perturbation: Perturbation, draw_seed: int) -> list[dict[str, float]]:
    """The factors of every plant of ``perturbation``: one dict, or one per Monte-Carlo draw.

    Draw ``i`` takes each ranged factor uniformly from ``[lo, hi]``, in the order of the file,
    from ``numpy.random.default_rng([draw_seed, crc32(name)])``: the same campaign file gives the
    same plants on every machine.
    """
    if perturbation.draws is None:
        return [dict(perturbation.factors)]
    import numpy as np  # here: a worker unpickling a cell does not draw

    rng = np.random.default_rng([draw_seed, zlib.crc32(perturbation.name.encode())])
    plants = []
    for _ in range(perturbation.draws):
        drawn = {key: float(rng.uniform(lo, hi)) for key, (lo, hi) in perturbation.ranges.items()}
        plants.append({**perturbation.factors, **drawn})
    return plants


def _combined(first: Mapping[str, float], then: Mapping[str, float]) -> dict[str, float]:
    """Factors of the scenario's own ``[rig.perturb]`` and the campaign's, multiplied."""
    out = dict(first)
    for key, factor in then.items():
        out[key] = out.get(key, 1.0) * factor
    return out


def _cell_scenario(
    scenario: Scenario,
    campaign: Campaign,
    factors: Mapping[str, float],
    rig_doc: dict[str, Any],
    index: int,
) -> tuple[Scenario, tuple[tuple[str, str], ...]]:
    """The scenario a cell runs (the plant's factors in its ``[rig.perturb]``: the run applies
    them and gives the controller its datasheet), and the files it needs beside it."""
    cell = with_faults(scenario, campaign.faults) if campaign.faults else scenario
    perturb = _combined(scenario.rig_perturb, factors)
    try:
        check_rig_text(rig_to_toml(apply_factors(rig_doc, perturb)), f"the rig of {scenario.name}")
    except ConfigError as err:
        raise campaign.error(
            "name", f"on the rig of {scenario.name}: {err}", index, f"perturb[{index}]"
        ) from err
    cell = replace(cell, rig_perturb=perturb)
    files: list[tuple[str, str]] = []
    # a file of the user's travels with the cell: the worker may be another machine
    if scenario.controller_datasheet:
        sheet = Path(controller_datasheet(scenario))
        if sheet.parent != configs_dir():
            cell = replace(cell, controller_datasheet="controller.toml")
            files.append(("controller.toml", sheet.read_text(encoding="utf-8")))
    if not rig_is_shipped(scenario):
        cell = replace(cell, rig="rig.toml")
        files.append(("rig.toml", rig_to_toml(rig_doc)))
    return cell, tuple(files)


def expand(
    campaign: Campaign,
    cell_timeout_s: float | None = None,
    expect: Mapping[str, str] | None = None,
) -> list[CellSpec]:
    """Every cell of ``campaign``, in matrix order (scenario, controller, plant, seed).

    :raises ConfigError: an unknown scenario, a factor on a key the scenario's rig lacks, or a
        plant out of the rig's valid ranges; the message names the campaign key and line.
    """
    scenarios: list[tuple[Scenario, dict[str, Any]]] = []
    for i, name in enumerate(campaign.scenarios):
        try:
            scenario = load_scenario(name, base=campaign.base_dir)
            rig_doc = rig_document(scenario)
        except ConfigError as err:
            raise campaign.error("scenarios", str(err), label=f"scenarios[{i}]") from err
        if any(s.name == scenario.name for s, _ in scenarios):
            raise campaign.error(
                "scenarios",
                f"{name!r}: a second scenario named {scenario.name!r}",
                label=f"scenarios[{i}]",
            )
        valid, rig_name = perturbable_keys(rig_doc), rig_source(scenario).name
        for p_index, p in enumerate(campaign.perturbations):
            for key in (*p.factors, *p.ranges):
                if key not in valid:
                    raise campaign.error(
                        key,
                        f"not a numeric key of the rig file {rig_name} of scenario "
                        f"{scenario.name}; valid: {valid}",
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
            for p, draw, factors, (cell_scenario, files) in variants:
                width = len(str((p.draws or 1) - 1))
                label = p.name if draw is None else f"{p.name}-{draw:0{width}d}"
                for seed in campaign.seeds:
                    cells.append(
                        CellSpec(
                            cell_id=_slug(f"{scenario.name}__{controller}__{label}__seed{seed}"),
                            scenario=campaign.cell_scenario(cell_scenario),
                            controller=controller,
                            seed=seed,
                            perturb=p.name,
                            draw=draw,
                            factors=tuple(factors.items()),
                            bus=campaign.bus,
                            mode=campaign.mode,
                            rrd=campaign.rrd,
                            timeout_s=timeout_s,
                            files=files,
                            expect=dict(expect or {}),
                        )
                    )
    seen: set[str] = set()
    for cell in cells:
        if cell.cell_id in seen:
            raise ConfigError(
                f"{campaign.source}: two cells are named {cell.cell_id!r}: "
                "controller names must differ in letters, digits, _ . - "
                "(other characters become _ in folder names)"
            )
        seen.add(cell.cell_id)
    return cells
