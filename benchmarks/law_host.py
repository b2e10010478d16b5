"""Cost of running a user's law in its own process (the law host) instead of in the node.

    python benchmarks/law_host.py [--steps 2000] [--repeat 5]

The same user law (``tests.controller.user_law_example:FeedForwardPI``) steps through the same
measurements twice: in this process (the baseline: the class called directly) and through
:class:`controller.sandbox.SandboxedLaw` (two pipes, one JSON line each way, and the compute-time
bookkeeping). Each figure is the median over ``--repeat`` passes of the mean per step; the start
of a law host (import and ``from_config``) is timed once.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.api import Measurement, Reference
from controller.config import load_config
from controller.registry import resolve
from controller.sandbox import SandboxedLaw

SPEC = "tests.controller.user_law_example:FeedForwardPI"


def _per_step_s(law: object, steps: int) -> float:
    m0, r0 = Measurement(0.0, 0.2, 0.0, 0.0), Reference(0.2, 1e-3)
    state = law.initial_state(m0, r0)  # type: ignore[attr-defined]
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        m = Measurement(k * 0.08, 0.2 + k * 8e-5, 1e-3, 0.08)
        state, _ = law.step(state, m, Reference(0.2 + k * 8e-5, 1e-3))  # type: ignore[attr-defined]
    return (time.perf_counter() - t0) / steps


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeat", type=int, default=5)
    args = p.parse_args()
    plant = load_config("lab").plant_spec()
    direct = resolve(SPEC).from_config(plant, {})
    t0 = time.perf_counter()
    hosted = SandboxedLaw(SPEC, plant, {})
    start_s = time.perf_counter() - t0
    try:
        base = statistics.median(_per_step_s(direct, args.steps) for _ in range(args.repeat))
        host = statistics.median(_per_step_s(hosted, args.steps) for _ in range(args.repeat))
    finally:
        hosted.close()
    print(f"law in the node (baseline): {base * 1e6:8.1f} us/step")
    print(
        f"law in its law host       : {host * 1e6:8.1f} us/step  ({host / base:.0f} x, "
        f"{host / 0.08 * 100:.3f} % of an 80 ms period)"
    )
    print(f"law host start            : {start_s * 1e3:8.1f} ms (once per run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
