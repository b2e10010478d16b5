"""The rig and the controller built from their command lines, for the in-process switchboard.

Each node is built as its package's ``main(argv)`` builds it, without opening a bus or serving it:
the same options, the same checks (a bad input is a :class:`~protocol.errors.ConfigError`), the
same node object. :func:`build` returns it with the bus spec of its command line, whether it exits
on a BenchSync Stop, and what must be closed at the end (a user law's host process).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import Any

import can

from bench.inprocess import Built, receives_ids
from protocol.errors import ConfigError


class _Adapter:
    """Gives a node the switchboard's interface (name, receives, on_frame, on_idle, stopped)."""

    def __init__(self, name: str, node: Any, receives: frozenset[int]) -> None:
        self.name = name
        self.node = node
        self.receives = receives
        self.on_frame: Callable[[can.Message, float], list[can.Message]] = node.on_frame
        idle = getattr(node, "on_idle", None)
        self.on_idle: Callable[[float], list[can.Message]] = idle or node.poll

    @property
    def stopped(self) -> bool:
        return bool(self.node.stopped)


def _shell_build(module: str) -> Callable[[list[str]], tuple[Any, str]] | None:
    build = getattr(importlib.import_module(f"{module}.cli"), "build", None)
    return build if callable(build) else None


def _exit_on_stop(argv: Sequence[str]) -> bool:
    return "--exit-on-stop" in argv


def build_rig(argv: Sequence[str]) -> Built:
    """The rig emulator of ``python -m rig_emulator ARGV``."""
    build = _shell_build("rig_emulator")
    if build is not None:
        node, spec = build(list(argv))
        return Built(_logic("rig", node), spec, _exit_on_stop(argv), getattr(node, "close", None))
    from rig_emulator import node as rig_node
    from rig_emulator.cli import build_parser
    from rig_emulator.params import load_rig
    from rig_emulator.plant_faults import load_faults

    args = build_parser().parse(list(argv))
    params = load_rig(args.rig)
    faults = load_faults(args.faults) if args.faults else None
    start = None if args.start_position_mm is None else args.start_position_mm * 1e-3
    if start is not None and not params.stroke_min_m <= start <= params.stroke_max_m:
        raise ConfigError(
            f"--start-position-mm {args.start_position_mm!r} is outside the stroke of rig "
            f"{params.name!r}"
        )
    node = rig_node.RigNode(
        params, start_position_m=start, latency_s=args.latency_s, seed=args.seed, faults=faults
    )
    node.state = "Ready"  # what the serve loop does before anything else
    return Built(_logic("rig", node), args.bus, bool(args.exit_on_stop), None)


def build_controller(argv: Sequence[str]) -> Built:
    """The controller of ``python -m controller ARGV``."""
    build = _shell_build("controller")
    if build is not None:
        node, spec = build(list(argv))
        close = getattr(node, "close", None)
        return Built(_logic("controller", node), spec, _exit_on_stop(argv), close)
    from controller import node as ctl_node
    from controller.cli import parser
    from controller.config import load_config
    from controller.registry import build_loop, read_gains

    args = parser().parse(list(argv))
    config = load_config(args.datasheet)
    gains = read_gains(args.gains) if args.gains else None
    loop = build_loop(args.law, config, gains=gains, velocity=args.velocity)
    close = getattr(loop.law, "close", None)
    node = ctl_node.ControllerNode(loop, config.group_mask, period_s=config.period_s)
    return Built(
        _logic("controller", node),
        args.bus,
        bool(args.exit_on_stop),
        close if callable(close) else None,
    )


def _logic(name: str, node: Any) -> Any:
    receives = getattr(node, "receives", None)
    if receives is None:  # the nodes before the Node protocol: their receiver's names
        from controller import node as ctl_node
        from rig_emulator import node as rig_node

        names = rig_node._RECEIVES if name == "rig" else ctl_node.RECEIVES
        receives = receives_ids(names)
    if getattr(node, "name", None) == name and hasattr(node, "on_idle"):
        return node
    return _Adapter(name, node, frozenset(receives))


BUILDERS: dict[str, Callable[[Sequence[str]], Built]] = {
    "rig_emulator": build_rig,
    "controller": build_controller,
}
