"""Command line of the rig emulator: ``python -m rig_emulator --rig lab --bus zenoh:rig1 ...``.

``build(argv)`` parses the options and makes the :class:`rig_emulator.node.RigNode` without opening
a bus (a bad input raises :class:`protocol.errors.ConfigError` with its one-line reason); it returns
the node and its bus spec, for a caller that moves frames itself. ``main(argv)`` builds, opens the
bus through :func:`protocol.bus.open_bus`, serves the node with :func:`protocol.node.serve` until
SIGINT/SIGTERM (or a BenchSync Stop with ``--exit-on-stop``), shuts the bus down and prints why it
ended. The bench may call ``main([...])`` in a thread (no signal handlers there).
``export_fmu(rig, out)`` writes the rig's plant and sensors as an FMU (``bench fmu export``).
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from protocol import realtime
from protocol.argparsing import SEED, OneLineParser, bounded_int, finite_float
from protocol.errors import ConfigError, HilError
from protocol.node import DIAG_EVERY_MAX, signal_range

if TYPE_CHECKING:
    import argparse

    from rig_emulator.fmu_export import ExportedRig
    from rig_emulator.node import RigNode

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
#: Longest command latency accepted (lockstep emulation of a slow controller).
LATENCY_MAX_S = 60.0


def _position_mm() -> Callable[[str], float]:
    """--start-position-mm: a finite number inside the DBC's EncoderPosition range."""
    from protocol import codec

    lo, hi = signal_range(codec.load(), "RigFeedback", "EncoderPosition")
    return finite_float(lo, hi, unit="mm")


def build_parser(prog: str = "python -m rig_emulator") -> OneLineParser:
    parser = OneLineParser(
        prog=prog,
        description=(
            "Emulated shield-machine thrust rig on a CAN bus: LuGre-friction plant, valves, "
            "encoder "
            "(0.005 mm) and 0-40 MPa gauges. Steps its plant on every BenchSync and answers "
            "RigFeedback, RigPressures, RigTruth and Heartbeat_Rig. See docs/rig.md."
        ),
    )
    parser.add_argument(
        "--rig",
        required=True,
        metavar="lab|machine|FILE",
        help="parameter set: 'lab', 'machine' (rig_emulator/rigs/*.toml) or a TOML "
        "file with the same keys",
    )
    parser.add_argument(
        "--bus",
        required=True,
        metavar="SPEC",
        help="bus spec for protocol.bus.open_bus: 'virtual[:CHANNEL]' (one "
        "process), 'zenoh:CHANNEL?connect=tcp/127.0.0.1:PORT', "
        "'socketcan:can0', ...",
    )
    parser.add_argument(
        "--start-position-mm",
        type=_position_mm(),
        default=None,
        metavar="X",
        help="initial position of the plant in mm (default: the rig file's "
        "start_position_m; must lie inside the stroke)",
    )
    parser.add_argument(
        "--latency-s",
        type=finite_float(0.0, LATENCY_MAX_S, unit="s"),
        default=0.0,
        metavar="S",
        help="lockstep only: ThrustCmd(k) applies from t_k + S instead of t_k "
        "(default 0). In realtime mode commands apply when they arrive.",
    )
    parser.add_argument(
        "--seed",
        type=SEED,
        default=None,
        metavar="N",
        help="seed of the gauge noise (pressure_noise_std_Pa of the rig file) "
        "and of the fault injection (default: unseeded)",
    )
    parser.add_argument(
        "--faults",
        default=None,
        metavar="FILE",
        help="TOML file of rig-side faults ([faults] with encoder, gauge, valve, "
        "load, friction tables; see rig_emulator/plant_faults.py)",
    )
    parser.add_argument(
        "--diag-every",
        type=bounded_int(1, DIAG_EVERY_MAX),
        default=1,
        metavar="N",
        help="send RigTruth only on steps k with k %% N == 0; in lockstep N is also the "
        "heartbeat interval in steps, the rig's own and the one its watchdog expects of the "
        "controller (default 1: every step; see docs/hil.md 'Frame rates')",
    )
    parser.add_argument(
        "--exit-on-stop",
        action="store_true",
        help="exit with status 0 when a BenchSync Stop arrives (the bench uses "
        "it); otherwise go to Ready and wait for the next run",
    )
    parser.add_argument(
        "--arm",
        action="store_true",
        help="allow sending on a real CAN interface (without it a real bus is "
        "receive-only; virtual and zenoh need no arming)",
    )
    realtime.add_arguments(parser, "rig")
    parser.add_argument(
        "--check",
        action="store_true",
        help="only check the rig file, the faults and the start position, open "
        "no bus; exit 0 (valid) or 2 (the one-line reason on stderr)",
    )
    parser.add_argument(
        "--log-level",
        default="WARNING",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="logging level on stderr (default WARNING)",
    )
    return parser


@contextmanager
def _signals(stop: threading.Event, why: list[str]) -> Iterator[None]:
    """SIGINT/SIGTERM set ``stop`` (only in the main thread: the bench runs main() in a thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        why.append(f"signal {signal.Signals(signum).name}")
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _build(argv: list[str] | None, prog: str) -> tuple[RigNode, argparse.Namespace]:
    """Parse ``argv`` and make the node; :class:`ConfigError` (or another :class:`HilError`) on a
    bad input, ``SystemExit`` for ``--help``."""
    args = build_parser(prog).parse(argv)
    from rig_emulator.node import RigNode
    from rig_emulator.params import load_rig
    from rig_emulator.plant_faults import load_faults

    params = load_rig(args.rig)
    faults = load_faults(args.faults) if args.faults else None
    start = None if args.start_position_mm is None else args.start_position_mm * 1e-3
    if start is not None and not params.stroke_min_m <= start <= params.stroke_max_m:
        raise ConfigError(
            f"--start-position-mm {args.start_position_mm!r} is outside the stroke of rig "
            f"{params.name!r}: [{params.stroke_min_m * 1e3:g}, {params.stroke_max_m * 1e3:g}]"
            " mm"
        )
    node = RigNode(
        params,
        start_position_m=start,
        latency_s=args.latency_s,
        seed=args.seed,
        faults=faults,
        diag_every=args.diag_every,
    )
    return node, args


def build(argv: list[str] | None) -> tuple[RigNode, str]:
    """The rig node of ``argv`` and its bus spec, without opening a bus or serving.

    :raises ConfigError: a bad option, rig file, faults file or start position (one line).
    """
    try:
        node, args = _build(argv, "python -m rig_emulator")
    except ConfigError:
        raise
    except HilError as err:
        raise ConfigError(str(err)) from err
    return node, str(args.bus)


def main(
    argv: list[str] | None = None,
    *,
    stop_event: threading.Event | None = None,
    prog: str = "python -m rig_emulator",
) -> int:
    """Run the rig emulator; returns the exit status (0 ok, 1 runtime error, 2 bad options).

    :param stop_event: set it to stop the emulator from another thread (in-process use).
    """
    try:
        node, args = _build(argv, prog)
    except SystemExit as exc:  # --help; keep it an int for threads
        return int(exc.code or 0)
    except HilError as err:
        print(f"rig_emulator: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    if threading.current_thread() is threading.main_thread():  # in a bench thread: not our logs
        logging.basicConfig(
            level=args.log_level, stream=sys.stderr, format="rig_emulator %(levelname)s %(message)s"
        )
    if args.check:
        return EXIT_OK
    from protocol.bus import open_bus
    from protocol.node import serve

    stop = stop_event or threading.Event()
    why: list[str] = []
    try:  # before the bus: zenoh's threads inherit the policy
        rt = realtime.apply_for_node(args)
    except ConfigError as err:
        print(f"rig_emulator: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        bus = open_bus(args.bus, arm=args.arm, role="rig")
    except HilError as err:
        print(f"rig_emulator: error: cannot open bus {args.bus!r}: {err}", file=sys.stderr)
        return EXIT_USAGE
    status = EXIT_OK
    try:
        with _signals(stop, why):
            reason = serve(
                bus, node, stop, exit_on_stop=args.exit_on_stop, gc_pacer=realtime.pacer_for(rt)
            )
        if why:
            reason = why[0]
    except HilError as err:
        reason = f"error: {err}"
        status = EXIT_ERROR
    except Exception as err:  # report, never hang silently
        logging.getLogger(__name__).exception("rig emulator failed")
        reason = f"internal error: {type(err).__name__}: {err}"
        status = EXIT_ERROR
    finally:
        bus.shutdown()
    drops = node.dropped_frames
    print(
        f"rig_emulator: exit ({reason}); state {node.state}, {node.sync_count} syncs, "
        f"dropped crc={drops['crc_errors']} counter={drops['counter_errors']} "
        f"rejected={drops['rejected']}",
        file=sys.stderr,
    )
    if node.last_rejected:
        print(f"rig_emulator: last rejected frame: {node.last_rejected}", file=sys.stderr)
    return status


def export_fmu(rig: str, out_path: str | Path) -> ExportedRig:
    """Export rig ``rig`` (``lab``, ``machine``, ``lab-hydraulic``, ``machine-hydraulic`` or a
    rig file) as the co-simulation FMU ``out_path`` (``bench fmu export --rig``;
    :func:`rig_emulator.fmu_export.export_rig_fmu`).

    :raises ConfigError: an unknown or invalid rig, a bad output path, pythonfmu missing (one
        line each; exit 2).
    """
    from rig_emulator.fmu_export import export_rig_fmu

    return export_rig_fmu(rig, out_path)
