"""The rig and the controller built from their command lines, for the in-process switchboard.

Each node is built by its package's public ``build(argv)`` (``rig_emulator.cli.build``,
``controller.cli.build``): the same options and checks as ``python -m rig_emulator`` and
``python -m controller`` (a bad input is a :class:`~protocol.errors.ConfigError`), the same node
object, without a bus opened or served. The node satisfies :class:`protocol.node.Node`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from bench.run.inprocess import Built


def _exit_on_stop(argv: Sequence[str]) -> bool:
    return "--exit-on-stop" in argv


def build_rig(argv: Sequence[str]) -> Built:
    """The rig emulator of ``python -m rig_emulator ARGV``."""
    from rig_emulator.cli import build

    node, spec = build(list(argv))
    return Built(node, spec, _exit_on_stop(argv), getattr(node, "close", None))


def build_controller(argv: Sequence[str]) -> Built:
    """The controller of ``python -m controller ARGV`` (its ``close`` ends a user law's host)."""
    from controller.cli import build

    node, spec = build(list(argv))
    return Built(node, spec, _exit_on_stop(argv), node.close)


BUILDERS: dict[str, Callable[[Sequence[str]], Built]] = {
    "rig_emulator": build_rig,
    "controller": build_controller,
}
