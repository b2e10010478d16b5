"""``python -m bench`` is the ``bench`` command."""

import signal
import sys


def _terminated(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt("SIGTERM")


if {"run", "report", "compare", "export", "runs"} & set(sys.argv[1:2]):
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even if the parent ignored it
    signal.signal(signal.SIGTERM, _terminated)  # bench.cli.main names it in the outcome
try:
    from bench.cli import entry
except KeyboardInterrupt as stop:  # while the command starts: one line, no traceback
    reason = f"interrupted by the user ({str(stop) or 'SIGINT'}) before the run started"
    args = sys.argv[1:]
    out = next((a.split("=", 1)[1] for a in args if a.startswith("--out=")), None)
    if out is None and "--out" in args[:-1]:
        out = args[args.index("--out") + 1]
    if args[:1] == ["run"] and out is not None:  # the outcome where the run would have been
        from bench.record.folder import write_interrupted

        write_interrupted(out, reason, scenario=args[1] if len(args) > 1 else None)
    print(f"bench: error: {reason}", file=sys.stderr)
    sys.exit(3)

sys.exit(entry())
