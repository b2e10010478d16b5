"""Lockstep over zenoh, three OS processes: a step's frames one sample each against one batch.

    python benchmarks/zenoh_lockstep.py [--repeat 3] [--diag-every 1 10]

Method: ``bench run exp1`` (controller ``lugre-tuned``, lockstep, the rerun recording on) over
``zenoh:zl_<random>``, the bench, the rig emulator and the controller as three OS processes, at
each ``--diag-every`` N, in two cases measured in this same run, interleaved ``--repeat`` times
(a slow moment of the machine hits every case), median reported:

- ``per frame`` (baseline): the bus option ``batch=false``: every frame is its own zenoh sample,
  as python-can's ``send`` alone does;
- ``batched``: the default: a node's answers to the frames it already received leave as one
  sample (``protocol.node.serve``), and so do the bench's frames of a step
  (``bench.run.wall_loop.WallClockLoop``): the same frames in the same order.

Figures: x real time (simulated time over the wall time of the step loop), the step loop's wall
time per step, the bench process's CPU in the loop per step, the node processes' CPU per step
(their whole life: start-up included), frames per step (the CAN log). Wall time depends on how
much of the machine the run gets; CPU time much less. Every run must pass with the same metrics.
Target: >= 100x real time with the recorder (aim 200x).
"""

from __future__ import annotations

import os

os.environ["CI"] = "1"  # before anything imports rerun

import argparse
import resource
import statistics
import sys
import tempfile
import uuid
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.run.runner import RunOptions, run_scenario
from bench.scenario.load import Scenario, load_scenario

TARGET_RTF = 100.0
CONTROLLER = "lugre-tuned"
CASES = {"per frame": "?batch=false", "batched": ""}  # bus spec options


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_once(scenario: Scenario, tmp: Path, options: str, diag_every: int) -> dict[str, Any]:
    """The summary of one ``bench run`` of ``scenario`` over zenoh (bus ``options``), with the
    node processes' CPU time (``nodes_cpu_s``)."""
    bus = f"zenoh:zl_{uuid.uuid4().hex[:10]}{options}"  # a channel of its own: no cross-talk
    run = RunOptions(
        controller=CONTROLLER,
        bus=bus,
        out=tmp / uuid.uuid4().hex[:8],
        diag_every=diag_every,
    )
    nodes0 = _children_cpu_s()
    s = dict(run_scenario(scenario, run).summary)
    s["nodes_cpu_s"] = _children_cpu_s() - nodes0
    outcome = s.get("outcome", s.get("verdict"))
    if outcome != "pass" or s["frames"]["missed_steps"]:
        print(f"  warning: {bus} N={diag_every}: {outcome}, {s['frames']['missed_steps']} missed")
    return s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--diag-every", type=int, nargs="+", default=[1, 10])
    args = parser.parse_args(argv)
    scenario = load_scenario("exp1")
    steps = scenario.steps + 1
    runs: dict[tuple[int, str], list[dict[str, Any]]] = {
        (n, c): [] for n in args.diag_every for c in CASES
    }
    with tempfile.TemporaryDirectory(prefix="zenoh_lockstep_") as tmp:
        for _ in range(args.repeat):
            for n in args.diag_every:
                for case, options in CASES.items():
                    runs[(n, case)].append(run_once(scenario, Path(tmp), options, n))
    print(
        f"lockstep over zenoh: {scenario.name} with {CONTROLLER}, rrd, {steps} steps, "
        f"3 processes, median of {args.repeat} interleaved runs"
    )
    print(
        f"  {'N':>3s} {'case':10s} {'x real time':>12s} {'loop us/step':>13s} "
        f"{'bench CPU us/step':>18s} {'nodes CPU us/step':>18s} {'frames/step':>12s} "
        f"{'final e mm':>11s}"
    )
    med: dict[tuple[int, str], dict[str, float]] = {}
    for (n, case), summaries in runs.items():
        m = {
            key: statistics.median(float(s[key]) for s in summaries)
            for key in ("realtime_factor", "loop_wall_s", "loop_cpu_s", "nodes_cpu_s")
        }
        med[(n, case)] = m
        last = summaries[-1]
        print(
            f"  {n:3d} {case:10s} {m['realtime_factor']:12.1f} "
            f"{m['loop_wall_s'] / steps * 1e6:13.0f} {m['loop_cpu_s'] / steps * 1e6:18.0f} "
            f"{m['nodes_cpu_s'] / steps * 1e6:18.0f} {last['frames']['logged'] / steps:12.1f} "
            f"{last['metrics']['final_error_mm']:11.3f}"
        )
    for n in args.diag_every:
        base, new = med[(n, "per frame")], med[(n, "batched")]
        rtf = new["realtime_factor"]
        print(
            f"  N={n}: batched / per frame: x real time {rtf / base['realtime_factor']:.2f}, "
            f"bench loop CPU {new['loop_cpu_s'] / base['loop_cpu_s']:.2f}, "
            f"nodes CPU {new['nodes_cpu_s'] / base['nodes_cpu_s']:.2f}"
        )
        met = "MET" if rtf >= TARGET_RTF else "NOT MET"
        print(f"  target >= {TARGET_RTF:.0f}x, N={n}: x{rtf:.1f}  {met}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
