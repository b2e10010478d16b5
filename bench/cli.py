"""The ``bench`` command: ``run``, ``scenarios``, ``runs``, ``campaign``, ``rig``, ``controller``,
``fmu export``.

Exit codes: 0 pass, 1 fail (the controller's fault), 2 a usage or configuration error (the message
says what is wrong and what is valid), 3 error (the run is invalid, not the controller's fault).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from protocol.argparsing import SEED, OneLineParser, bounded_int, finite_float
from protocol.errors import ConfigError, HilError

EXIT_PASS, EXIT_FAIL, EXIT_USAGE, EXIT_ERROR = 0, 1, 2, 3
# argparse prints these as they are: plain text, no reStructuredText markup
DESCRIPTION = (
    "Hardware-in-the-loop bench for the advancing control of shield tunnelling machines: run a "
    "scenario against the rig and judge it, list the built-in scenarios and past runs, or start "
    "the rig emulator or the controller alone."
)
EPILOG = (
    "exit status: 0 pass, 1 fail (the controller's fault), 2 a usage or configuration error, "
    "3 error (the run was invalid, not the controller's fault)"
)
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
NODE_COMMANDS = {"rig": "rig_emulator", "controller": "controller"}
#: the commands whose parser (``add_cli``) lives in the module that runs them
MODULE_COMMANDS = {
    "export": "bench.record.export",
    "record": "bench.record.rebuild",
    "report": "bench.report.run_report",
    "compare": "bench.report.compare",
    "reproduce": "bench.report.reproduce",
}
COMMANDS = ("run", "scenarios", "runs", "campaign", "rig", "controller", "fmu", *MODULE_COMMANDS)
#: set by :func:`entry`: this process is the ``bench`` command and ends with it (a test calling
#: :func:`main` is not: a campaign then starts no process that would outlive it)
_WHOLE_PROCESS = [False]


def _add_run(sub: argparse._SubParsersAction) -> None:
    from protocol.node import DIAG_EVERY_MAX

    p = sub.add_parser(
        "run",
        help="run a scenario against the rig and judge it",
        description="Run SCENARIO (a built-in name or a TOML path): start the rig "
        "emulator and the controller, drive the clock, record, judge.",
    )
    p.add_argument("scenario", help="built-in name (see: bench scenarios) or path to a TOML file")
    p.add_argument(
        "--controller",
        default="lugre",
        help="lugre | baseline | lugre-limited | baseline-limited | lugre-tuned | pid | "
        "module:Class | fmu:PATH.fmu (a co-simulation FMU, docs/fmi.md) | external "
        "(default: lugre)",
    )
    p.add_argument(
        "--rig",
        default="emulated",
        choices=["emulated", "external"],
        help="start the rig emulator, or use a rig already on the bus",
    )
    p.add_argument(
        "--bus",
        default="virtual",
        help="virtual | zenoh[:<channel>] | <python-can interface>:<channel> "
        "(default: virtual, everything in this process)",
    )
    p.add_argument("--mode", default="lockstep", choices=["lockstep", "realtime"])
    p.add_argument("--out", type=Path, help="run folder (default: a new one under recordings/)")
    p.add_argument(
        "--seed", type=SEED, default=0, help="seed of every random source, 0 to 2**64-1 (default 0)"
    )
    p.add_argument(
        "--arm",
        action="store_true",
        help="allow sending on a real CAN interface (required for anything but virtual and zenoh)",
    )
    p.add_argument("--no-rrd", action="store_true", help="do not write the rerun recording")
    p.add_argument(
        "--latency-s",
        type=finite_float(0.0, 60.0, unit="s"),
        default=0.0,
        help="lockstep: delay of the thrust command at the rig (default 0)",
    )
    p.add_argument(
        "--diag-every",
        type=bounded_int(1, DIAG_EVERY_MAX),
        default=1,
        metavar="N",
        help="RigTruth and ControllerDiag only on steps k with k %% N == 0, heartbeats every N "
        "steps in lockstep (default 1: every step; docs/hil.md 'Frame rates')",
    )
    p.add_argument(
        "--peer-timeout-s",
        type=finite_float(0.001, 3600.0, unit="s"),
        default=10.0,
        help="liveness guard: a step no peer answered for this long ends the run as "
        "an error naming who was silent (default 10; never decides a result)",
    )
    p.add_argument(
        "--startup-timeout-s",
        type=finite_float(0.001, 3600.0, unit="s"),
        default=60.0,
        help="wait this long for the rig and the controller to be ready (default 60)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace the run already in the --out folder"
    )
    p.add_argument(
        "--faults", type=Path, help="TOML with a [faults] table, merged over the scenario's own"
    )
    from bench.run.options import add_realtime_arguments

    add_realtime_arguments(p)
    p.add_argument(
        "--max-steps",
        type=bounded_int(1, 2**32),
        default=None,
        metavar="N",
        help="refuse a scenario of more than N steps (default 1080000: a day at 80 ms)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--no-report",
        action="store_true",
        help="do not write report.html (bench report) into the run folder",
    )
    p.set_defaults(func=_do_run)


def _do_run(args: argparse.Namespace) -> int:
    """``bench run``; SIGINT or SIGTERM before the run takes the signals over is still an
    outcome: ``error`` in ``--out``'s summary.json (when given and free), exit 3."""
    try:
        return _run(args)
    except KeyboardInterrupt as stop:
        from bench.record.folder import write_interrupted

        reason = f"interrupted by the user ({str(stop) or 'SIGINT'}) before the run started"
        if args.out is not None:
            write_interrupted(args.out, reason, scenario=args.scenario, controller=args.controller)
        print(f"bench: error: {reason}", file=sys.stderr)
        return EXIT_ERROR


def _run(args: argparse.Namespace) -> int:
    from bench.run.runner import RunOptions, run_scenario
    from bench.scenario.fault_tables import load_faults_file
    from bench.scenario.load import load_scenario, with_faults

    _check_run_args(args)
    scenario = load_scenario(args.scenario)
    if args.faults is not None:
        scenario = with_faults(scenario, load_faults_file(args.faults))
    options = RunOptions(
        controller=args.controller,
        rig=args.rig,
        bus=args.bus,
        mode=args.mode,
        out=args.out,
        seed=args.seed,
        arm=args.arm,
        record_rrd=not args.no_rrd,
        command_latency_s=args.latency_s,
        diag_every=args.diag_every,
        peer_timeout_s=args.peer_timeout_s,
        startup_timeout_s=args.startup_timeout_s,
        overwrite=args.overwrite,
        progress=not args.quiet and sys.stderr.isatty(),
        rt=args.rt,
        cpus=args.cpus,
        **({} if args.max_steps is None else {"max_steps": args.max_steps}),
    )
    print(
        f"bench: running {scenario.name} with {options.controller} on {options.bus} "
        f"({options.mode})",
        flush=True,
    )
    result = run_scenario(scenario, options)
    s = result.summary
    m = s["metrics"]
    print(f"outcome: {s['outcome']}")
    for failure in s["reasons"]:
        print(f"  - {failure}")
        if s["outcome"] in ("config-error", "error"):
            print(f"bench: {s['outcome']}: {failure}", file=sys.stderr)
    print(
        f"  settle_time_s={m.get('settle_time_s')} "
        f"final_error_mm={_fmt(m.get('final_error_mm'))} "
        f"max_error_mm={_fmt(m.get('max_error_mm'))} "
        f"peak_thrust_kN={_fmt(m.get('peak_thrust_kN'))} "
        f"realtime_factor={s.get('realtime_factor')}"
    )
    print(f"folder: {result.folder}")
    log = result.folder / "can.log"
    recorded = log.is_file() and log.stat().st_size > 0
    recorded &= not any(r.startswith("the bench cannot write") for r in s["reasons"])
    if not args.no_report and recorded and not s.get("interrupted"):  # else: nothing to show,
        # or the user wants out
        from bench.report.run_report import write_report_safely

        write_report_safely(result.folder)
    return result.exit_code


def _check_run_args(args: argparse.Namespace) -> None:
    """What argparse cannot see: the run folder and a real interface must be usable."""
    from bench.record.folder import check_path
    from protocol import bus as bus_mod

    if args.out is not None:
        check_path(args.out)
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise ConfigError(f"--out {args.out}: is a file; give a folder (new, or empty)")
    if args.out is not None and not args.out.exists():
        parent = next((p for p in args.out.parents if p.exists()), None)
        if parent is not None and not parent.is_dir():
            raise ConfigError(f"--out {args.out}: {parent} is a file, not a folder")
    if bus_mod.is_real_interface(args.bus) and args.arm:  # can the interface be opened at all?
        bus_mod.open_bus(args.bus, arm=False, role="bench").shutdown()


def _fmt(x: float | None) -> str:
    return "null" if x is None else f"{x:.4g}"


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_do_scenarios)


def _do_scenarios(args: argparse.Namespace) -> int:
    from bench.scenario.load import builtin_names, load_scenario

    for name in builtin_names():
        print(f"{name:8s} {load_scenario(name).description}")
    return EXIT_PASS


def _add_campaign(sub: argparse._SubParsersAction) -> None:
    from bench.campaign.options import add_arguments  # light: Dask comes with the command

    p = sub.add_parser(
        "campaign",
        help="run a matrix of runs on Dask, collect the results",
        description="Run every cell of a campaign FILE (scenarios x controllers x seeds x "
        "plants) as one bench run each, on a LocalCluster or an existing Dask cluster; write "
        "results.parquet/.csv, junit.xml and report.html. Exit 0 all passed, 1 some failed, "
        "2 bad file or options, 3 some could not run.",
    )
    add_arguments(p)
    p.set_defaults(func=_do_campaign)


def _do_campaign(args: argparse.Namespace) -> int:
    if args.scheduler is None and _WHOLE_PROCESS[0]:  # its workers' fork server imports meanwhile
        from bench.campaign import forkserver

        forkserver.start()
    from bench.campaign.command import main as campaign_main

    return campaign_main(args)


def _add_node(sub: argparse._SubParsersAction, name: str, module: str, what: str) -> None:
    p = sub.add_parser(
        name,
        help=f"start the {what} alone (its own options follow)",
        add_help=False,
        prefix_chars="\0",
    )
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=lambda args: _do_node(name, args.rest, _log_level(args)))


def _do_node(name: str, rest: list[str], level: str | None) -> int:
    if NODE_COMMANDS[name] == "rig_emulator":
        from rig_emulator.cli import main
    else:
        from controller.cli import main
    try:
        return int(main(_node_log_options(rest, level), prog=f"bench {name}") or 0)
    except SystemExit as exit_:  # the node's own --help or usage error
        return int(exit_.code or 0) if isinstance(exit_.code, int | None) else EXIT_USAGE


def _add_fmu(sub: argparse._SubParsersAction) -> None:
    from controller.cli import LAW_NAMES

    p = sub.add_parser(
        "fmu",
        help="export a control law or the emulated rig as an FMU (docs/fmi.md)",
        description="Functional Mock-up Units (FMI 2.0 co-simulation) for the engineers' tools.",
    )
    fmu_sub = p.add_subparsers(dest="fmu_command", required=True, metavar="COMMAND")
    e = fmu_sub.add_parser(
        "export",
        help="write a law or the rig as a co-simulation FMU",
        description="Export one of the project's laws (with its datasheet) or the emulated rig "
        "(plant, valves, sensors) as an FMI 2.0 co-simulation FMU (pythonfmu).",
    )
    what = e.add_mutually_exclusive_group(required=True)
    what.add_argument("--controller", help=f"{' | '.join(LAW_NAMES)} | module:Class")
    what.add_argument("--rig", help="lab | machine | lab-hydraulic | machine-hydraulic | FILE")
    e.add_argument("--datasheet", help="with --controller: lab | machine | FILE (default: lab)")
    e.add_argument("--gains", help="with --controller: TOML file replacing the law's table")
    e.add_argument("-o", "--out", required=True, help="the FMU to write (*.fmu)")
    e.set_defaults(func=_do_fmu_export)


def _do_fmu_export(args: argparse.Namespace) -> int:
    if args.rig is not None:
        for option in ("datasheet", "gains"):
            if getattr(args, option) is not None:
                raise ConfigError(f"--{option}: only with --controller, not with --rig")
        from rig_emulator.cli import export_fmu as export_rig

        rig = export_rig(args.rig, args.out)
        print(f"fmu: {rig.path} (model {rig.model_identifier}: rig {args.rig})")
        return EXIT_PASS
    from controller.cli import export_fmu as export_law
    from protocol.files import toml_lines

    datasheet = args.datasheet or "lab"
    law = export_law(args.controller, datasheet, args.out, args.gains)
    print(f"fmu: {law.path} (model {law.model_identifier}: law {args.controller} on {datasheet})")
    print(
        f"run it as --controller fmu:{law.path}; the [fmu] table of the datasheet that runs it "
        "as the native law runs:"
    )
    print("\n".join(toml_lines(law.fmu_table, "fmu")))
    return EXIT_PASS


# -- common options: version, logging ------------------------------------------------------------


def _add_log_options(parser: argparse.ArgumentParser, *, top: bool) -> None:
    """``-v/--verbose`` and ``--log-level``, before the command (``top``) or after it."""
    unset = None if top else argparse.SUPPRESS  # a command's default must not undo bench's
    group = parser.add_argument_group("logging")
    group.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0 if top else unset,
        help="more log output on stderr: -v info, -vv debug, -vvv the libraries' debug too",
    )
    group.add_argument(
        "--log-level",
        type=str.upper,
        choices=LOG_LEVELS,
        default=unset,
        metavar="LEVEL",
        help="log level on stderr: debug, info, warning (the default) or error",
    )


def _log_level(args: argparse.Namespace) -> str | None:
    """The level asked for with --log-level or -v; None when neither was given."""
    if getattr(args, "log_level", None):
        return str(args.log_level)
    verbose = getattr(args, "verbose", 0) or 0
    return None if verbose == 0 else "INFO" if verbose == 1 else "DEBUG"  # -vvv: setup_logging


#: the project's own loggers; every other (matplotlib, numba, PIL, asyncio, distributed, ...)
#: stays at WARNING below -vvv
OWN_LOGGERS = ("bench", "protocol", "rig_emulator", "controller")


def setup_logging(level: str | None, verbose: int) -> None:
    """stderr logging: the project's loggers at ``level`` (default WARNING), the libraries' at
    WARNING unless -vvv (then everything at DEBUG)."""
    everything = verbose >= 3
    logging.basicConfig(
        level="DEBUG" if everything else "WARNING",
        stream=sys.stderr,
        format="%(name)s %(levelname)s %(message)s",
    )
    own = "DEBUG" if everything else level  # None: as the root logger says
    for name in OWN_LOGGERS:
        logging.getLogger(name).setLevel(own or logging.NOTSET)


def _node_log_options(rest: list[str], level: str | None) -> list[str]:
    """A node's own options with bench's -v/-vv turned into the node's --log-level."""
    words = {"-v": "INFO", "--verbose": "INFO", "-vv": "DEBUG"}
    out = [w for w in rest if w not in words]
    asked = [words[w] for w in rest if w in words]
    level = "DEBUG" if len(asked) > 1 or "DEBUG" in asked else (asked[0] if asked else level)
    if level is not None and not any(w.startswith("--log-level") for w in out):
        out += ["--log-level", level]
    return out


def _version() -> str:
    from bench.record.provenance import package_version

    return f"bench (shield-hil) {package_version()}"


def command_of(argv: list[str]) -> str | None:
    """The command ``argv`` names (its first word that is not one of bench's own options), or
    None when it names none or asks bench itself for ``--help``; ``""`` for ``--version`` (no
    command's parser needed)."""
    words = iter(argv)
    for word in words:
        if word in ("-h", "--help"):
            return None
        if word == "--version":
            return ""
        if word == "--log-level":  # its value follows
            next(words, None)
        elif not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(only: str | None = None) -> OneLineParser:
    """The ``bench`` parser: every command's, or (``only``) just that command's (none for
    ``""``), so that a command imports no other command's modules (each parses the same either
    way)."""
    parser = OneLineParser(prog="bench", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=_version())
    _add_log_options(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    builders = {
        "run": _add_run,
        "scenarios": _add_scenarios,
        "runs": _add_runs,
        "campaign": _add_campaign,
        "rig": lambda s: _add_node(s, "rig", "rig_emulator", "rig emulator"),
        "controller": lambda s: _add_node(s, "controller", "controller", "controller"),
        "fmu": _add_fmu,
    }
    for name in COMMANDS:
        if only is not None and name != only:
            continue
        if name in MODULE_COMMANDS:
            importlib.import_module(MODULE_COMMANDS[name]).add_cli(sub)
        else:
            builders[name](sub)
    for name, command_parser in sub.choices.items():
        if name not in NODE_COMMANDS:  # the nodes parse their own --log-level
            _add_log_options(command_parser, top=False)
    return parser


def _add_runs(sub: argparse._SubParsersAction) -> None:
    from bench.record import runs

    runs.add_parser(sub)


def _terminated(signum: int, _frame: object) -> None:
    """SIGTERM outside a run (a run takes the signals over and writes its outcome)."""
    raise KeyboardInterrupt(signal.Signals(signum).name)


def stop_signals_interrupt() -> None:
    """From the first line: SIGINT raises KeyboardInterrupt even when the parent ignored it (a
    script's background job), SIGTERM too (named); a run takes both over while it runs."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _terminated)


def main(argv: list[str] | None = None) -> int:
    """The ``bench`` command; SIGINT or SIGTERM outside a run is one line and exit 3."""
    words = sys.argv[1:] if argv is None else argv
    if "campaign" not in words and not NODE_COMMANDS.keys() & set(words):
        stop_signals_interrupt()  # a campaign and the nodes handle their own signals
    try:
        return _main(argv)
    except KeyboardInterrupt as stop:
        name = str(stop) or "SIGINT"
        print(f"bench: error: interrupted ({name}) outside a run", file=sys.stderr)
        return EXIT_ERROR


def entry() -> int:
    """The ``bench`` process: :func:`main` (knowing that this process is the command's own, see
    :data:`_WHOLE_PROCESS`), then, once rerun or Dask was used, the process ends at once. Every
    recording is finished by then (:meth:`bench.record.viz.RerunRecording.close`), but rerun's
    own shutdown at the interpreter's exit waits for good on a file sink that failed (a full
    disk), after the outcome and the summary were written; a campaign has closed its cluster
    and written its folder, and the interpreter's own shutdown of Dask's modules and threads
    would add half a second to it."""
    _WHOLE_PROCESS[0] = True
    code = main()
    if "rerun" in sys.modules or "distributed" in sys.modules:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _main(argv: list[str] | None) -> int:
    words = argv if argv is not None else sys.argv[1:]
    parser = build_parser(command_of(words))
    try:
        args = parser.parse(words)
    except SystemExit as exit_:  # --help
        return EXIT_USAGE if exit_.code not in (0, None) else EXIT_PASS
    except ConfigError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    if args.command not in NODE_COMMANDS:  # a node sets up its own logging
        setup_logging(_log_level(args), getattr(args, "verbose", 0) or 0)
    try:
        return int(args.func(args))
    except BrokenPipeError:  # the reader went away (bench runs | head): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # a quiet exit flush
        return EXIT_PASS
    except ConfigError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except HilError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return EXIT_FAIL


if __name__ == "__main__":
    sys.exit(entry())
