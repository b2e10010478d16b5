"""Run every benchmark one after another, each as its own subprocess, and print its output.

    python benchmarks/run_all.py [--skip NAME ...]

Runs every ``benchmarks/*.py`` except this file and ``soak.py`` (10 minutes, not for CI), in name
order, with the same Python and ``CI=1``; each benchmark measures its own baseline. Prints a
closing table of exit codes and wall times (a benchmark exits 1 when it misses a target, which
is reported, not treated as a crash; read each output for its targets: not every benchmark
sets its exit code from them). Exits 0 when every benchmark ran to completion (exit 0 or
1), 2 when one crashed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
EXCLUDED = {"run_all.py", "soak.py"}


def benchmarks() -> list[Path]:
    return sorted(p for p in HERE.glob("*.py") if p.name not in EXCLUDED)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip", nargs="*", default=[], help="benchmark names to leave out")
    args = parser.parse_args(argv)
    env = {**os.environ, "CI": "1", "PYTHONUNBUFFERED": "1"}
    results: list[tuple[str, int, float]] = []
    for path in benchmarks():
        if path.stem in args.skip or path.name in args.skip:
            continue
        print(f"===== {path.name} =====", flush=True)
        t0 = time.perf_counter()
        code = subprocess.call([sys.executable, str(path)], cwd=HERE.parent, env=env)
        results.append((path.name, code, time.perf_counter() - t0))
        print(flush=True)
    print("===== summary =====")
    for name, code, wall in results:
        state = {0: "ran (exit 0)", 1: "ran, target(s) NOT met (exit 1)"}.get(
            code, f"CRASHED (exit {code})"
        )
        print(f"  {name:18s} {wall:7.1f} s  {state}")
    return 2 if any(code not in (0, 1) for _, code, _ in results) else 0


if __name__ == "__main__":
    sys.exit(main())
