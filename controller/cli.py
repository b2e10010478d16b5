"""``python -m controller``: run one control law as a node on a CAN bus.

    python -m controller --law lugre|lugre-tuned|baseline|pid|module:Class|fmu:PATH.fmu --bus BUS \\
                         --datasheet lab|machine|FILE [--gains FILE] [--velocity NAME] [--arm]

The controller's plant knowledge is its datasheet (``controller/configs/*.toml``), never the
emulator's rig file. A user's law (``module:Class``) or a co-simulation FMU (``fmu:PATH.fmu``,
docs/fmi.md) runs in its own process (:mod:`controller.sandbox`). ``build(argv)`` makes the node
without opening a bus (the caller ends a user's law host with ``node.close()``); ``main(argv)``
builds, opens the bus and serves the node with :func:`protocol.node.serve`; the bench may call it
in a thread; ``export_fmu(...)`` writes a law as an FMU (``bench fmu export``). Exit codes: 0
after a clean stop, 2 for a bad option or configuration (one line on stderr naming it), 1 for a
failure while running (a user's law that dies while starting).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from controller.config import CONFIGS_DIR, RigConfig, load_config
from controller.estimators import ESTIMATORS
from controller.loop import ControlLoop
from controller.registry import BUILTIN, build_loop, check_datasheet, describe, read_gains
from protocol import realtime
from protocol.argparsing import OneLineParser, bounded_int
from protocol.errors import ConfigError, HilError
from protocol.node import DIAG_EVERY_MAX

if TYPE_CHECKING:
    from controller.fmu_export import ExportedLaw
    from controller.node import ControllerNode

LOG = logging.getLogger("controller")
EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
#: the built-in ``--law`` names (any other law is a ``module:Class``)
LAW_NAMES: tuple[str, ...] = tuple(BUILTIN)


def parser(prog: str = "python -m controller") -> OneLineParser:
    p = OneLineParser(prog=prog, description=__doc__.split("\n")[0])
    p.add_argument(
        "--law",
        default="lugre",
        help=f"{' | '.join(BUILTIN)} | module:Class | fmu:PATH.fmu (default: lugre)",
    )
    p.add_argument(
        "--bus", default="virtual", help="bus spec, e.g. virtual, zenoh:rig1?connect=..."
    )
    p.add_argument(
        "--datasheet",
        "--rig",
        dest="datasheet",
        default="lab",
        help="the controller's datasheet: lab | machine (controller/configs) | a "
        "controller config TOML file (--rig is the older name)",
    )
    p.add_argument("--gains", default=None, help="TOML file replacing the law's [laws.*] table")
    p.add_argument(
        "--velocity",
        default=None,
        choices=sorted(ESTIMATORS),
        help="override the law's velocity estimator",
    )
    p.add_argument(
        "--diag-every",
        type=bounded_int(1, DIAG_EVERY_MAX),
        default=1,
        metavar="N",
        help="send ControllerDiag only on steps k with k %% N == 0; in lockstep N is also the "
        "heartbeat interval in steps (default 1: every step; docs/hil.md 'Frame rates')",
    )
    p.add_argument("--arm", action="store_true", help="allow sending on a real CAN interface")
    p.add_argument(
        "--exit-on-stop", action="store_true", help="return when the bench sends BenchSync Stop"
    )
    realtime.add_arguments(p, "controller")
    p.add_argument(
        "--check",
        action="store_true",
        help="only build the law on its datasheet, open no bus; exit 0 or 2",
    )
    p.add_argument(
        "--log-level",
        default="WARNING",
        type=str.upper,
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
    )
    return p


def _build(
    argv: Sequence[str] | None, prog: str
) -> tuple[ControllerNode, argparse.Namespace, RigConfig]:
    """Parse ``argv``, build the law on its datasheet and make the node (no bus).

    :raises ConfigError: a bad option, datasheet, gains file or law name.
    :raises HilError: a user's law that failed while starting (the DUT's fault).
    """
    args = parser(prog).parse(list(argv) if argv is not None else None)
    config = load_config(args.datasheet)
    if args.check:  # every law of the datasheet, not only the one asked for
        check_datasheet(config)
    gains = read_gains(args.gains) if args.gains else None
    loop = build_loop(args.law, config, gains=gains, velocity=args.velocity)
    from controller.node import ControllerNode

    try:
        node = ControllerNode(
            loop, config.group_mask, period_s=config.period_s, diag_every=args.diag_every
        )
    except BaseException:
        _close_law(loop)
        raise
    return node, args, config


def _close_law(loop: ControlLoop) -> None:
    close = getattr(loop.law, "close", None)
    if callable(close):
        close()


def build(argv: Sequence[str] | None) -> tuple[ControllerNode, str]:
    """The controller node of ``argv`` and its bus spec, without opening a bus or serving. A user's
    law runs in its own process from here on: end it with ``node.close()``.

    :raises ConfigError: a bad option, datasheet, gains file or law name (one line).
    :raises HilError: a user's law that failed while starting.
    """
    node, args, _ = _build(argv, "python -m controller")
    return node, str(args.bus)


def main(
    argv: Sequence[str] | None = None,
    *,
    stop_event: threading.Event | None = None,
    prog: str = "python -m controller",
) -> int:
    """Run the controller node until stopped; see the module docstring for the exit codes."""
    try:
        node, args, config = _build(argv, prog)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except ConfigError as err:
        print(f"controller: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except HilError as err:  # a user's law that failed while starting: the DUT's fault
        print(f"controller: error: {err}", file=sys.stderr)
        return EXIT_ERROR
    if threading.current_thread() is threading.main_thread():  # in a bench thread: not our logs
        logging.basicConfig(
            level=args.log_level, format="%(asctime)s controller %(levelname)s %(message)s"
        )
    try:
        return _serve(args, node, config, stop_event)
    finally:
        node.close()


def _serve(
    args: argparse.Namespace,
    node: ControllerNode,
    config: RigConfig,
    stop_event: threading.Event | None,
) -> int:
    if args.check:
        return EXIT_OK
    from protocol.bus import open_bus  # the bus machinery only for a run
    from protocol.node import serve

    try:  # before the bus: zenoh's threads inherit the policy
        rt = realtime.apply_for_node(args)
    except ConfigError as err:
        print(f"controller: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        bus = open_bus(args.bus, arm=args.arm, role="controller")
    except HilError as err:
        print(f"controller: error: cannot open bus {args.bus!r}: {err}", file=sys.stderr)
        return EXIT_USAGE
    stop = stop_event or threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    LOG.info("law %s on %s (%s), bus %s", args.law, config.name, config.source, args.bus)
    try:
        why = serve(
            bus, node, stop, exit_on_stop=args.exit_on_stop, gc_pacer=realtime.pacer_for(rt)
        )
        LOG.info("controller ends: %s", why)
        if node.last_error:
            print(f"controller: {node.state} ({node.reason}): {node.last_error}", file=sys.stderr)
        return EXIT_OK
    except KeyboardInterrupt:
        return EXIT_OK
    except HilError as err:
        print(f"controller: error: {err}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        bus.shutdown()


def datasheet_path(name: str) -> Path:
    """The file a shipped datasheet name (``lab``, ``machine``) stands for in ``--datasheet``."""
    return CONFIGS_DIR / f"{name}.toml"


def resolved_configuration(law: str, datasheet: str) -> dict[str, object]:
    """What ``--law LAW --datasheet DATASHEET`` runs with once its table is resolved (a run's trace;
    :func:`controller.registry.describe`). :raises ConfigError: as the node would."""
    return describe(law, load_config(datasheet))


def export_fmu(
    law: str, datasheet: str, out_path: str | Path, gains_file: str | Path | None = None
) -> ExportedLaw:
    """Export law ``law`` (a built-in name or ``module:Class``) on ``datasheet`` as the
    co-simulation FMU ``out_path`` (``bench fmu export --controller``;
    :func:`controller.fmu_export.export_law_fmu`), with ``--gains FILE``'s table if given.

    :raises ConfigError: an unknown law or datasheet, a bad gains file, a bad output path,
        pythonfmu missing (one line each; exit 2).
    """
    from controller.fmu_export import export_law_fmu

    gains = read_gains(gains_file) if gains_file else None
    return export_law_fmu(law, datasheet, out_path, gains=gains)
