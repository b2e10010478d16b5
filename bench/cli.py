"""The ``bench`` command: ``run``, ``scenarios``, ``rig``, ``controller``.

Exit codes: 0 the verdict passed, 1 it failed, 2 a usage or configuration error (the message says
what is wrong and what is valid).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from protocol.errors import ConfigError, HilError

EXIT_PASS, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a scenario against the rig and judge it",
                       description="Run SCENARIO (a built-in name or a TOML path): start the rig "
                       "emulator and the controller, drive the clock, record, judge.")
    p.add_argument("scenario", help="built-in name (see `bench scenarios`) or path to a TOML")
    p.add_argument("--controller", default="lugre",
                   help="lugre | baseline | lugre-limited | baseline-limited | lugre-tuned | pid | "
                   "module:Class | external (default: lugre)")
    p.add_argument("--rig", default="emulated", choices=["emulated", "external"],
                   help="start the rig emulator, or use a rig already on the bus")
    p.add_argument("--bus", default="virtual",
                   help="virtual | zenoh[:<channel>] | <python-can interface>:<channel> "
                   "(default: virtual, everything in this process)")
    p.add_argument("--mode", default="lockstep", choices=["lockstep", "realtime"])
    p.add_argument("--out", type=Path, help="run folder (default: a new one under recordings/)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random source (default 0)")
    p.add_argument("--arm", action="store_true",
                   help="allow sending on a real CAN interface (required for anything but "
                   "virtual and zenoh)")
    p.add_argument("--no-rrd", action="store_true", help="do not write the rerun recording")
    p.add_argument("--latency-s", type=float, default=0.0,
                   help="lockstep: delay of the thrust command at the rig (default 0)")
    p.add_argument("--step-timeout-s", type=float, default=2.0,
                   help="lockstep: wall-clock wait for a thrust command before the step counts "
                   "as missed (default 2)")
    p.add_argument("--faults", type=Path, help="TOML with a [faults] table, merged over the "
                   "scenario's own")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-report", action="store_true",
                   help="do not write report.html (bench report) into the run folder")
    p.set_defaults(func=_do_run)


def _do_run(args: argparse.Namespace) -> int:
    from bench.fault_tables import load_faults_file
    from bench.runner import RunOptions, run_scenario
    from bench.scenario import load_scenario, with_faults

    scenario = load_scenario(args.scenario)
    if args.faults is not None:
        scenario = with_faults(scenario, load_faults_file(args.faults))
    options = RunOptions(
        controller=args.controller, rig=args.rig, bus=args.bus, mode=args.mode, out=args.out,
        seed=args.seed, arm=args.arm, record_rrd=not args.no_rrd,
        command_latency_s=args.latency_s, step_timeout_s=args.step_timeout_s,
        progress=not args.quiet and sys.stderr.isatty(),
    )
    print(f"bench: running {scenario.name} with {options.controller} on {options.bus} "
          f"({options.mode})", flush=True)
    result = run_scenario(scenario, options)
    s = result.summary
    m = s["metrics"]
    print(f"verdict: {s['verdict']}")
    for failure in s["failures"]:
        print(f"  - {failure}")
    print(f"  settle_time_s={m['settle_time_s']} final_error_mm={_fmt(m['final_error_mm'])} "
          f"max_error_mm={_fmt(m['max_error_mm'])} peak_thrust_kN={_fmt(m['peak_thrust_kN'])} "
          f"realtime_factor={s['realtime_factor']}")
    print(f"folder: {result.folder}")
    if not args.no_report:
        from bench.report import write_report_safely

        write_report_safely(result.folder)
    return result.exit_code


def _fmt(x: float | None) -> str:
    return "null" if x is None else f"{x:.4g}"


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_do_scenarios)


def _do_scenarios(args: argparse.Namespace) -> int:
    from bench.scenario import builtin_names, load_scenario

    for name in builtin_names():
        print(f"{name:8s} {load_scenario(name).description}")
    return EXIT_PASS


def _add_campaign(sub: argparse._SubParsersAction) -> None:
    from bench.campaign import add_arguments

    p = sub.add_parser("campaign", help="run a matrix of runs on Dask, collect the results",
                       description="Run every cell of a campaign FILE (scenarios x controllers x "
                       "seeds x plants) as one bench run each, on a LocalCluster or an existing "
                       "Dask cluster; write results.parquet/.csv, junit.xml and report.html. "
                       "Exit 0 all passed, 1 some failed, 2 bad file or options, 3 some could "
                       "not run.")
    add_arguments(p)
    p.set_defaults(func=_do_campaign)


def _do_campaign(args: argparse.Namespace) -> int:
    from bench.campaign import main as campaign_main

    return campaign_main(args)


def _add_node(sub: argparse._SubParsersAction, name: str, module: str, what: str) -> None:
    p = sub.add_parser(name, help=f"start the {what} alone (its own options follow)",
                       add_help=False, prefix_chars="\0")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=lambda args: _do_node(module, args.rest))


def _do_node(module: str, rest: list[str]) -> int:
    if module == "rig_emulator":
        from rig_emulator.cli import main
    else:
        from controller.cli import main
    return int(main(rest) or 0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_scenarios(sub)
    _add_campaign(sub)
    _add_node(sub, "rig", "rig_emulator", "rig emulator")
    _add_node(sub, "controller", "controller", "controller")
    from bench import compare, export, report, reproduce

    for command in (export, report, compare, reproduce):
        command.add_cli(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        return EXIT_USAGE if exit_.code not in (0, None) else EXIT_PASS
    try:
        return int(args.func(args))
    except ConfigError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except HilError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return EXIT_FAIL


if __name__ == "__main__":
    sys.exit(main())
