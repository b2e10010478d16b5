"""``python -m controller``: run one control law as a node on a CAN bus.

    python -m controller --law lugre|lugre-tuned|baseline|pid|module:Class --bus BUS \\
                         --rig lab|machine|FILE [--gains FILE] [--velocity NAME] [--arm]

``main(argv)`` is also what the bench calls in a thread on the virtual bus. Exit codes: 0 after a
clean stop, 2 for a bad option or configuration (the message names it), 1 for a failure while
running.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence

from controller.config import load_config
from controller.estimators import ESTIMATORS
from controller.node import ControllerNode, run
from controller.registry import BUILTIN, build_loop, read_gains
from protocol.errors import ConfigError, HilError

LOG = logging.getLogger("controller")


def parser(prog: str = "python -m controller") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    p.add_argument("--law", default="lugre",
                   help=f"{' | '.join(BUILTIN)} | module:Class (default: lugre)")
    p.add_argument("--bus", default="virtual",
                   help="bus spec, e.g. virtual, zenoh:rig1?connect=...")
    p.add_argument("--rig", default="lab", help="lab | machine | a controller config TOML file")
    p.add_argument("--gains", default=None, help="TOML file replacing the law's [laws.*] table")
    p.add_argument("--velocity", default=None, choices=sorted(ESTIMATORS),
                   help="override the law's velocity estimator")
    p.add_argument("--arm", action="store_true", help="allow sending on a real CAN interface")
    p.add_argument("--exit-on-stop", action="store_true",
                   help="return when the bench sends BenchSync Stop")
    p.add_argument("--log-level", default="WARNING")
    return p


def main(argv: Sequence[str] | None = None, *, stop_event: threading.Event | None = None,
         prog: str = "python -m controller") -> int:
    """Run the controller node until stopped; see the module docstring for the exit codes."""
    args = parser(prog).parse_args(list(argv) if argv is not None else None)
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s controller %(levelname)s %(message)s")
    try:
        config = load_config(args.rig)
        gains = read_gains(args.gains) if args.gains else None
        loop = build_loop(args.law, config, gains=gains, velocity=args.velocity)
    except ConfigError as err:
        print(f"controller: {err}", file=sys.stderr)
        return 2
    from protocol.bus import open_bus  # the bus machinery only when there is a run to do

    try:
        bus = open_bus(args.bus, arm=args.arm, role="controller")
    except HilError as err:
        print(f"controller: {err}", file=sys.stderr)
        return 2
    stop = stop_event or threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = ControllerNode(loop, config.group_mask, period_s=config.period_s)
    LOG.info("law %s on %s (%s), bus %s", args.law, config.name, config.source, args.bus)
    try:
        why = run(bus, node, stop, exit_on_stop=args.exit_on_stop)
        LOG.info("controller ends: %s", why)
        return 0
    except KeyboardInterrupt:
        return 0
    except HilError as err:
        print(f"controller: {err}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()
