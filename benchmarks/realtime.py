"""Realtime under load, with and without the realtime profile (``--rt``): four cases side by side.

    python benchmarks/realtime.py [--duration-s 60] [--busy 2] [--rrd] [--case NAME ...]
                                  [--bus-options K=V&...] [--bench-arg ARG ...] [--env K=V ...]
                                  [--repeat N]

Method: ``bench run exp1 --mode realtime --bus zenoh:<random>`` (bench, rig emulator and
controller as three OS processes), cut to ``--duration-s`` seconds of exp1, four times in one
invocation: idle and with ``--busy`` busy-loop processes (``while True: pass`` at the default
policy, nice 0, each ended by its pid after the case and bounded by RLIMIT_CPU), each without and
with ``--rt``. The baseline is the first case: the default scheduling on the machine as it is.
Figures from each run's own ``summary.json`` ``timing``: sync jitter (BenchSync sent vs its slot)
and command latency (BenchSync(k) sent to ThrustCmd(k) received), p50 / p99 / max in ms; the
steps that missed a deadline; the policy the kernel reported for the bench's thread. The
command latency's two parts as the bench sees them are printed beside: the rig's response
(BenchSync(k) sent to RigFeedback(k) received) and the controller's response (RigFeedback(k)
received to ThrustCmd(k) received; the hub to the controller and back included).
The machine's load average is printed beside: it is shared, and the figures say so.

To compare one setting with another: ``--case busy-rt`` runs that case alone (``idle``,
``idle-rt``, ``busy``, ``busy-rt``; repeatable, in the order given), ``--bus-options`` adds
zenoh bus options to the run's bus spec (the bench passes them to its nodes), ``--bench-arg``
passes an argument to ``bench run``, ``--env`` sets a variable in the bench's environment (its
nodes inherit it), and ``--repeat N`` runs the cases N times, alternated.

Targets (docs/benchmarks.md): with ``--rt`` and two busy loops, sync jitter p99 <= 0.5 ms,
command latency p99 <= 2 ms, no missed step; idle at least as good.

Length: one command measuring the four cases side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.scenario.load import load_scenario
from protocol import realtime

REPO = Path(__file__).resolve().parents[1]
BUSY = "while True: pass"
BUSY_CPU_LIMIT_S = 900  # a busy loop left behind dies by itself (RLIMIT_CPU)
TARGETS = {"sync_jitter_ms_p99": 0.5, "command_latency_ms_p99": 2.0, "missed_deadlines": 0}


def _busy_limits() -> None:
    resource.setrlimit(resource.RLIMIT_CPU, (BUSY_CPU_LIMIT_S, BUSY_CPU_LIMIT_S))
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # never real-time


def _scenario(folder: Path, duration_s: float) -> Path:
    exp1 = load_scenario("exp1")
    cut = replace(
        exp1,
        duration_s=duration_s,
        speeds=tuple(c for c in exp1.speeds if c.at_s < duration_s),
        loads=tuple(c for c in exp1.loads if c.at_s is None or c.at_s < duration_s),
    )
    path = folder / "exp1_cut.toml"
    path.write_text(cut.to_toml())
    return path


CASES = ("idle", "idle-rt", "busy", "busy-rt")


def run_case(
    scenario: Path,
    folder: Path,
    *,
    rt: bool,
    busy: int,
    rrd: bool,
    timeout_s: float,
    bus_options: str = "",
    bench_args: tuple[str, ...] = (),
    env_extra: dict[str, str] | None = None,
) -> dict[str, Any]:
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO), **(env_extra or {})}
    bus = f"zenoh:bm_rt_{uuid.uuid4().hex[:8]}" + (f"?{bus_options}" if bus_options else "")
    loops = [
        subprocess.Popen([sys.executable, "-c", BUSY], preexec_fn=_busy_limits) for _ in range(busy)
    ]
    load_before = os.getloadavg()[0]
    try:
        args = [
            sys.executable, "-m", "bench", "run", str(scenario), "--mode", "realtime",
            "--bus", bus, "--out", str(folder), "--quiet", "--no-report", *bench_args,
        ]  # fmt: skip
        if rt:
            args.append("--rt")
        if not rrd:
            args.append("--no-rrd")
        done = subprocess.run(
            args, env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout_s, check=False
        )
    finally:
        for proc in loops:  # ours, by pid
            proc.kill()
            proc.wait()
    if done.returncode == 2 or not (folder / "summary.json").exists():
        return {"refused": done.stderr.strip() or f"exit {done.returncode}, no summary"}
    s = json.loads((folder / "summary.json").read_text())
    t = s["timing"]
    return {
        "outcome": s["outcome"],
        "reasons": s["reasons"],
        "jitter": t["sync_jitter_ms"],
        "latency": t["command_latency_ms"],
        "rig": t.get("rig_response_ms") or {},
        "controller": t.get("controller_response_ms") or {},
        "missed": t["missed_deadlines"],
        "policy": (t.get("policy") or {}).get("bench", {}),
        "load": load_before,
        "writer_dropped": s["frames"]["writer"]["dropped"],
    }


def _row(name: str, r: dict[str, Any]) -> str:
    if "refused" in r:
        return f"| {name} | refused: {r['refused']} |"
    j, lat = r["jitter"], r["latency"]
    pol = r["policy"]
    return (
        f"| {name} | {pol.get('policy')} {pol.get('priority')} | {r['load']:.1f} | "
        f"{j['p50']} / {j['p99']} / {j['max']} | {lat['p50']} / {lat['p99']} / {lat['max']} | "
        f"{r['missed']} | {r['outcome']} |"
    )


def _parts_row(name: str, r: dict[str, Any]) -> str:
    if "refused" in r:
        return f"| {name} | refused |"
    rig, ctl = r["rig"], r["controller"]
    return (
        f"| {name} | {rig.get('p50')} / {rig.get('p99')} / {rig.get('max')} | "
        f"{ctl.get('p50')} / {ctl.get('p99')} / {ctl.get('max')} |"
    )


def _env_pair(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE")
    return key, value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--busy", type=int, default=2, help="busy-loop processes (default 2)")
    parser.add_argument("--rrd", action="store_true", help="also write run.rrd (default: not)")
    parser.add_argument(
        "--case", action="append", choices=CASES, help="run this case only (repeatable)"
    )
    parser.add_argument("--bus-options", default="", help="zenoh bus options, k=v&k2=v2")
    parser.add_argument(
        "--bench-arg", action="append", default=[], help="an argument for bench run"
    )
    parser.add_argument(
        "--env", action="append", type=_env_pair, default=[], help="NAME=VALUE for the bench"
    )
    parser.add_argument("--repeat", type=int, default=1, help="run the cases N times")
    args = parser.parse_args(argv)
    why = realtime.missing_privilege()
    print(f"cores: {os.cpu_count()}, real-time privilege: {why or 'granted'}")
    names = {
        "idle": ("idle, default policy (baseline)", False, 0),
        "idle-rt": ("idle, --rt", True, 0),
        "busy": (f"{args.busy} busy loops, default policy", False, args.busy),
        "busy-rt": (f"{args.busy} busy loops, --rt", True, args.busy),
    }
    cases = [names[c] for c in (args.case or CASES)]
    results: list[tuple[str, dict[str, Any]]] = []
    with tempfile.TemporaryDirectory(prefix="bm_realtime_") as tmp:
        scenario = _scenario(Path(tmp), args.duration_s)
        for round_ in range(args.repeat):
            for i, (name, rt, busy) in enumerate(cases):
                label = name if args.repeat == 1 else f"{name} #{round_ + 1}"
                result = run_case(
                    scenario, Path(tmp) / f"case{round_}_{i}", rt=rt, busy=busy, rrd=args.rrd,
                    timeout_s=args.duration_s * 3 + 120, bus_options=args.bus_options,
                    bench_args=tuple(args.bench_arg), env_extra=dict(args.env),
                )  # fmt: skip
                results.append((label, result))
                print(f"  {label}: done", flush=True)
    print()
    extra = " ".join(
        [f"bus options {args.bus_options}"] * bool(args.bus_options)
        + [f"bench args {' '.join(args.bench_arg)}"] * bool(args.bench_arg)
        + [f"env {' '.join(f'{k}={v}' for k, v in args.env)}"] * bool(args.env)
    )
    print(
        f"exp1, {args.duration_s:g} s realtime on zenoh (80 ms period), rrd {args.rrd}"
        + (f", {extra}" if extra else "")
    )
    print()
    print(
        "| case | bench policy | load avg | sync jitter p50 / p99 / max (ms) | "
        "command latency p50 / p99 / max (ms) | missed deadlines | outcome |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, r in results:
        print(_row(name, r))
    print()
    print(
        "| case | rig's response p50 / p99 / max (ms) | controller's response "
        "p50 / p99 / max (ms) |"
    )
    print("|---|---|---|")
    for name, r in results:
        print(_parts_row(name, r))
    last = results[-1][1]
    if "refused" not in last and cases[-1][1] and cases[-1][2]:
        print()
        checks = {
            "sync_jitter_ms_p99": last["jitter"]["p99"],
            "command_latency_ms_p99": last["latency"]["p99"],
            "missed_deadlines": last["missed"],
        }
        for key, value in checks.items():
            target = TARGETS[key]
            verdict = "met" if value is not None and value <= target else "NOT met"
            print(f"target {key} <= {target:g} under load with --rt: {value} ({verdict})")
    for name, r in results:
        if "refused" not in r and r["outcome"] != "pass":
            print(f"{name}: {r['outcome']}: {'; '.join(r['reasons'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
