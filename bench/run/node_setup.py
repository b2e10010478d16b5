"""A run's inputs and nodes: the files the nodes read, their command lines, how they run.

A node runs as its own OS process on every bus between processes, as a thread on the ``virtual``
bus in realtime, and on the in-process switchboard (:mod:`bench.run.inprocess`, no thread) on the
``virtual`` bus in lockstep, unless the bus-fault table needs the wall clock (delays, a babbling
node) or the run asks for threads (:attr:`bench.run.runner.RunOptions.node_threads`).
"""

from __future__ import annotations

import functools
import importlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.run import nodes as nodes_mod
from bench.run.inprocess import Switchboard, SyncNode
from bench.run.options import realtime_profile
from bench.run.sync_nodes import BUILDERS
from bench.scenario import node_inputs
from bench.scenario.load import Scenario, faults_to_toml
from controller import cli as controller_cli
from protocol import bus as bus_mod
from protocol.bus_faults import BusFaults, parse_bus_faults
from protocol.errors import ConfigError

Plan = tuple[str, str, list[str]]  # (name, module, argv)


@dataclass
class Inputs:
    """What :func:`write_inputs` wrote: the rig file the emulator gets, the bus-fault table."""

    rig_file: Path
    bus_faults_path: Path | None = None
    bus_faults: BusFaults | None = None


def write_inputs(scenario: Scenario, options: Any, folder: Path, *, in_process: bool) -> Inputs:
    """scenario.toml and faults.toml of the run, the DUT's datasheet and the configuration its law
    resolves to (``controller_resolved.json``, a trace), the (perturbed) rig file."""
    s = scenario
    (folder / "scenario.toml").write_text(s.to_toml())
    faults = s.faults
    inputs = Inputs(Path())
    if faults:
        path = folder / "faults.toml"
        path.write_text("\n".join(faults_to_toml(faults, "faults")) + "\n")
        if faults.get("bus"):
            bus_faults = parse_bus_faults(faults["bus"], default_seed=options.seed)
            if in_process and any(n.crash_after_frames >= 0 for n in bus_faults.nodes):
                raise ConfigError(
                    "faults.bus.node.crash_after_frames kills a process: it "
                    "needs a bus between processes (--bus zenoh), not virtual"
                )
            inputs.bus_faults_path, inputs.bus_faults = path, bus_faults
    if options.controller != "external":  # the DUT's own datasheet, as it got it
        datasheet = Path(node_inputs.controller_datasheet(s))
        shutil.copyfile(datasheet, folder / "controller.toml")
        resolved = controller_cli.resolved_configuration(
            options.controller, str(datasheet)
        )  # the trace, not an input
        (folder / "controller_resolved.json").write_text(json.dumps(resolved, indent=2) + "\n")
    inputs.rig_file = node_inputs.write_rig_file(s, folder)  # perturbed as the scenario says
    return inputs


def role_bus(bus_spec: str, inputs: Inputs | None, seed: int, role: str) -> str:
    """The bus spec for ``role``: the run's bus, plus the fault table when there is one."""
    if inputs is None or inputs.bus_faults_path is None:
        return bus_spec
    p = bus_mod.parse_bus_spec(bus_spec)
    extra = (
        ("faults", str(inputs.bus_faults_path)),
        ("fault_role", role),
        ("fault_seed", str(seed)),
    )
    return str(bus_mod.BusSpec(p.interface, p.channel, p.options + extra))


def plans(
    scenario: Scenario, options: Any, folder: Path, inputs: Inputs, bus_spec: str
) -> list[Plan]:
    """Each node's (name, package, argv); a bad input is a ConfigError before any node starts."""
    o = options
    out: list[Plan] = []
    if o.rig == "emulated":
        rig_faults = scenario.faults.get("rig")
        faults_file = None
        if rig_faults:
            faults_file = folder / "rig_faults.toml"
            faults_file.write_text("\n".join(faults_to_toml(rig_faults, "faults")) + "\n")
        args = nodes_mod.rig_args(
            scenario,
            str(inputs.rig_file),
            role_bus(bus_spec, inputs, o.seed, "rig"),
            seed=o.seed,
            latency_s=o.command_latency_s,
            diag_every=o.diag_every,
            faults_file=faults_file,
        )
        out.append(("rig", "rig_emulator", args))
    if o.controller != "external":
        args = nodes_mod.controller_args(
            o.controller,
            node_inputs.controller_datasheet(scenario),
            role_bus(bus_spec, inputs, o.seed, "controller"),
            diag_every=o.diag_every,
        )
        out.append(("controller", "controller", args))
    profile = realtime_profile(scenario, o)
    if profile is not None:  # each node at its role's priority (protocol.realtime)
        for name, _, args in out:
            args += profile.for_role(name).node_args()
    for name, module, args in out:
        main = importlib.import_module(f"{module}.cli").main
        try:
            node_inputs.check_node(main, args, module)
        except ConfigError as err:
            if name == "rig":  # the complaint names this run's copy: say it of the user's file
                raise node_inputs.rig_file_error(scenario, err, main, args) from None
            raise
    return out


def synchronous(bus_spec: str, options: Any, inputs: Inputs | None) -> bool:
    """Whether the run's nodes go on the in-process switchboard (see the module docstring)."""
    from bench.run.inprocess import wall_clock_faults

    if bus_mod.parse_bus_spec(bus_spec).interface != "virtual" or options.mode != "lockstep":
        return False
    if getattr(options, "node_threads", False):
        return False
    faults = inputs.bus_faults if inputs is not None else None
    return faults is None or not wall_clock_faults(faults)


def sync_nodes(board: Switchboard, node_plans: list[Plan]) -> list[nodes_mod.Node]:
    """Each node for ``board``: built from its command line when started, behind its own bus."""
    return [
        SyncNode(board, name, args, functools.partial(BUILDERS[module], args))
        for name, module, args in node_plans
    ]
