"""Command line of the rig emulator: ``python -m rig_emulator --rig lab --bus zenoh:rig1 ...``.

``main(argv)`` parses the options, opens the bus through :func:`protocol.bus.open_bus`, runs a
:class:`rig_emulator.node.RigNode` with :func:`rig_emulator.node.run` until SIGINT/SIGTERM (or a
BenchSync Stop with ``--exit-on-stop``), shuts the bus down and prints why it ended. The bench calls
``main([...])`` in a thread for the in-process ``virtual`` bus (no signal handlers there).
"""

from __future__ import annotations

import logging
import math
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from protocol.argparsing import SEED, OneLineParser, finite_float
from protocol.errors import ConfigError, HilError

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
#: Longest command latency accepted (lockstep emulation of a slow controller).
LATENCY_MAX_S = 60.0


def _position_mm() -> Callable[[str], float]:
    """--start-position-mm: a finite number inside the DBC's EncoderPosition range."""
    from protocol import codec

    sig = codec.load().message("RigFeedback").get_signal_by_name("EncoderPosition")
    lo = sig.minimum if sig.minimum is not None else -math.inf
    hi = sig.maximum if sig.maximum is not None else math.inf
    return finite_float(float(lo), float(hi), unit="mm")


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
        args = build_parser(prog).parse(argv)
    except SystemExit as exc:  # --help; keep it an int for threads
        return int(exc.code or 0)
    except ConfigError as err:
        print(f"rig_emulator: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    if threading.current_thread() is threading.main_thread():  # in a bench thread: not our logs
        logging.basicConfig(
            level=args.log_level, stream=sys.stderr, format="rig_emulator %(levelname)s %(message)s"
        )
    from protocol.bus import open_bus
    from rig_emulator.node import RigNode, run
    from rig_emulator.params import load_rig
    from rig_emulator.plant_faults import load_faults

    try:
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
            params, start_position_m=start, latency_s=args.latency_s, seed=args.seed, faults=faults
        )
    except HilError as err:
        print(f"rig_emulator: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    if args.check:
        return EXIT_OK
    stop = stop_event or threading.Event()
    why: list[str] = []
    try:
        bus = open_bus(args.bus, arm=args.arm, role="rig")
    except HilError as err:
        print(f"rig_emulator: error: cannot open bus {args.bus!r}: {err}", file=sys.stderr)
        return EXIT_USAGE
    status = EXIT_OK
    try:
        with _signals(stop, why):
            reason = run(bus, node, stop, exit_on_stop=args.exit_on_stop)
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
