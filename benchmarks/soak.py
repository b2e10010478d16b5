"""Soak test (not in CI): a long realtime run over zenoh; lost frames, worst timing, memory growth.

    python benchmarks/soak.py [--minutes 10] [--out DIR] [--sample-s 10] [--rt] [--busy N]

Method: a scenario is built from exp1 with ``duration_s = 60 * minutes`` and, after exp1's first
30 s at 1 mm/s, a repeating speed profile of 30 s at 0.5 mm/s then 30 s at 0.1 mm/s (a
down-regulation every minute, 0.3 mm/s on average). The lab rig's stroke (``rigs/lab.toml``,
0-500 mm) bounds the travel: 205 mm + 30 mm + 0.3 mm/s * 570 s = 406 mm at 10 minutes; for longer
runs the profile is scaled down so that the end stays ``STROKE_MARGIN_MM`` short of the end stop.
The bench runs as a subprocess, ``python -m bench run <toml> --bus zenoh:soak_<random> --mode
realtime --out DIR``; psutil samples the resident memory (RSS) of the bench process and of its
children (rig emulator, controller) every ``--sample-s`` seconds. Reported: frames lost (the
bench's receiver, the nodes' heartbeats, per-step messages received vs steps run, missed steps),
the worst command latency and sync jitter, RSS at start / after warm-up / at end, and a verdict
on memory growth: < 10 % from the end of warm-up (``min(60 s, duration / 4)``) to the end. The
baseline is the same processes' memory at warm-up, measured in this run. ``--rt`` runs the bench
under its realtime profile (docs/hil.md, "Running against the real rig"); ``--busy N`` loads the
machine with N busy-loop processes (default policy, bounded by RLIMIT_CPU, ended by their pid)
for the whole run, as the realtime benchmark does. The run's missed deadlines and the policy in
force come from its ``summary.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.scenario.load import Scenario, SpeedChange, load_scenario
from rig_emulator.params import load_rig

CYCLE = ((30.0, 0.5), (30.0, 0.1))  # (seconds, mm/s), repeated after exp1's first 30 s
STROKE_MARGIN_MM = 25.0
TARGET_GROWTH_PCT = 10.0
PER_STEP = ("RigFeedback", "RigPressures", "ThrustCmd", "BenchSync", "LoadCmd")
BUSY = "while True: pass"


def _busy_limits(cpu_s: int) -> None:
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_s, cpu_s))  # a loop left behind dies by itself
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # never real-time


def soak_scenario(minutes: float) -> Scenario:
    """exp1, ``minutes`` long, with the repeating speed profile; never reaches the end stop."""
    base = load_scenario("exp1")
    duration = 60.0 * minutes
    first = base.speeds[0]
    t0 = base.speeds[1].at_s if len(base.speeds) > 1 else 30.0
    cycle_s = sum(d for d, _ in CYCLE)
    mean = sum(d * v for d, v in CYCLE) / cycle_s
    x_at_t0 = base.trajectory_start_mm + first.mm_per_s * min(t0, duration)
    room = load_rig(base.rig).stroke_max_m * 1e3 - STROKE_MARGIN_MM - x_at_t0
    scale = min(1.0, room / (max(mean * (duration - t0), 1e-9) * 1.1))  # 10 % for the peaks
    speeds = [SpeedChange(0.0, first.mm_per_s)]
    t = t0
    while t < duration:
        for d, v in CYCLE:
            if t < duration:
                speeds.append(SpeedChange(t, round(v * scale, 4)))
            t += d
    return dataclasses.replace(
        base,
        name=f"soak{minutes:g}min".replace(".", "_"),
        duration_s=duration,
        speeds=tuple(speeds),
        source="",
        description=f"soak: exp1 for {minutes:g} min, {CYCLE[0][1] * scale:.3g}/"
        f"{CYCLE[1][1] * scale:.3g} mm/s every {CYCLE[0][0]:.0f} s",
    )


def _role(proc: psutil.Process, bench_pid: int) -> str:
    if proc.pid == bench_pid:
        return "bench"
    try:
        cmd = " ".join(proc.cmdline())
    except psutil.Error:
        return "?"
    if "rig_emulator" in cmd:  # python -m bench.run.child BENCH_PID rig_emulator ...
        return "rig"
    if " controller" in cmd:
        return "controller"
    return f"pid{proc.pid}"


def sample(bench: psutil.Process) -> dict[str, float]:
    """RSS in MiB of the bench and each of its children, by role."""
    out: dict[str, float] = {}
    try:
        procs = [bench, *bench.children(recursive=True)]
    except psutil.Error:
        return out
    for proc in procs:
        try:
            out[_role(proc, bench.pid)] = proc.memory_info().rss / 2**20
        except psutil.Error:
            continue
    return out


Samples = list[tuple[float, dict[str, float]]]


def run(
    minutes: float, out: Path, sample_s: float, *, rt: bool = False, busy: int = 0
) -> tuple[dict[str, Any], Samples]:
    scenario = soak_scenario(minutes)
    out.mkdir(parents=True, exist_ok=True)
    toml = out / f"{scenario.name}.toml"
    toml.write_text(scenario.to_toml())
    run_dir = out / "run"
    channel = f"soak_{uuid.uuid4().hex[:10]}"
    argv = [
        sys.executable,
        "-m",
        "bench",
        "run",
        str(toml),
        "--bus",
        f"zenoh:{channel}",
        "--mode",
        "realtime",
        "--out",
        str(run_dir),
        "--quiet",
        "--no-report",  # the soak measures the run; the report is a separate job
        *(["--rt"] if rt else []),
    ]
    print(
        f"soak: {scenario.description}; {scenario.steps + 1} steps, realtime over zenoh:{channel}"
        f"{', --rt' if rt else ''}; {busy} busy-loop processes"
    )
    print(f"  {' '.join(argv[1:])}", flush=True)
    env = {**os.environ, "CI": "1"}
    cpu_s = int(60 * minutes) + 120
    loops = [
        subprocess.Popen([sys.executable, "-c", BUSY], preexec_fn=lambda: _busy_limits(cpu_s))
        for _ in range(busy)
    ]
    t_start = time.monotonic()
    try:
        summary, samples = _watch(argv, env, out, t_start, sample_s)
    finally:
        for loop in loops:  # ours, by pid
            loop.kill()
            loop.wait()
    return summary, samples


def _watch(
    argv: list[str], env: dict[str, str], out: Path, t_start: float, sample_s: float
) -> tuple[dict[str, Any], Samples]:
    samples: Samples = []
    run_dir = out / "run"
    with open(out / "bench.out", "wb") as log:
        proc = subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=Path(__file__).resolve().parents[1],
        )
        bench = psutil.Process(proc.pid)
        next_at = t_start + 3.0  # the nodes are up within ~2 s
        while proc.poll() is None:
            now = time.monotonic()
            if now >= next_at:
                s = sample(bench)
                if s:
                    samples.append((now - t_start, s))
                    roles = " ".join(f"{k} {v:.1f}" for k, v in sorted(s.items()))
                    print(f"  t = {now - t_start:6.0f} s  RSS MiB: {roles}", flush=True)
                next_at += sample_s
            time.sleep(min(0.5, max(0.01, next_at - time.monotonic())))
    print(f"  bench exited {proc.returncode} after {time.monotonic() - t_start:.0f} s")
    summary = json.loads((run_dir / "summary.json").read_text())
    return summary, samples


def report(summary: dict[str, Any], samples: Samples, duration_s: float) -> bool:
    steps = summary["steps"]
    fr = summary["frames"]
    rx = fr["dropped"]["bench"]
    print(
        f"run: verdict {summary['verdict']} {summary['failures'] or ''}; {steps} steps, "
        f"wall {summary['wall_s']:.1f} s, loop {summary['loop_wall_s']:.1f} s"
    )
    print(
        f"  frames: sent {fr['sent']}, received {fr['received']}, logged {fr['logged']}; "
        f"missed steps {fr['missed_steps']}"
    )
    print(
        f"  bench receiver: frames_lost {rx['frames_lost']}, crc {rx['crc_errors']}, "
        f"counter jumps {rx['counter_jumps']}, dropped {rx['dropped']}, "
        f"malformed {rx['malformed']}"
    )
    for node in ("rig", "controller"):
        print(f"  {node} (heartbeat): {fr['dropped'][node]}")
    by = fr["by_message"]
    short = {m: steps + (2 if m == "BenchSync" else 0) - by.get(m, 0) for m in PER_STEP}
    print(
        "  per-step messages, expected minus seen (BenchSync: + the 2 Stop frames): "
        + ", ".join(f"{m} {d:+d}" for m, d in short.items())
    )
    safety = summary["safety"]
    print(
        f"  safe-stop {safety['safe_stop']} {safety['reason'] or ''}; final position "
        f"{summary['metrics'].get('final_position_mm', 'n/a')}"
    )
    timing = summary["timing"]
    lat, jit = timing["command_latency_ms"], timing["sync_jitter_ms"]
    policy = (timing.get("policy") or {}).get("bench") or {}
    print(
        f"  scheduling (bench): {policy.get('policy', 'n/a')} {policy.get('priority', '')}; "
        f"missed deadlines {timing.get('missed_deadlines')}"
    )
    print(
        f"  command latency ms: p50 {lat['p50']}, p99 {lat['p99']}, max {lat['max']} (n {lat['n']})"
    )
    print(
        f"  sync jitter ms    : p50 {jit['p50']}, p99 {jit['p99']}, max {jit['max']} (n {jit['n']})"
    )
    warmup_s = min(60.0, duration_s / 4)
    ok = True
    if not samples:
        print("  memory: no samples")
        return False
    roles = sorted({r for _, s in samples for r in s})
    print(
        f"  memory (RSS MiB), warm-up {warmup_s:.0f} s, target growth after warm-up "
        f"< {TARGET_GROWTH_PCT:.0f} %:"
    )
    print(
        f"  {'process':11s} {'start':>8s} {'warm-up':>8s} {'end':>8s} {'peak':>8s} "
        f"{'growth':>8s}  verdict"
    )
    for role in roles:
        series = [(t, s[role]) for t, s in samples if s.get(role)]  # 0: a process ending
        if not series or role == "?":
            continue
        start = series[0][1]
        warm = next((v for t, v in series if t >= warmup_s), series[-1][1])
        end = series[-1][1]
        growth = (end / warm - 1.0) * 100.0
        good = growth < TARGET_GROWTH_PCT
        ok &= good
        print(
            f"  {role:11s} {start:8.1f} {warm:8.1f} {end:8.1f} "
            f"{max(v for _, v in series):8.1f} {growth:+7.1f}%  {'MET' if good else 'NOT MET'}"
        )
    missed = timing.get("missed_deadlines") or 0
    lost = rx["frames_lost"] + fr["missed_steps"] + sum(max(0, d) for d in short.values())
    print(
        f"soak verdict: memory {'MET' if ok else 'NOT MET'}; "
        f"{'no' if lost == 0 else lost} frames lost / steps missed; "
        f"{'no' if missed == 0 else missed} missed deadlines; "
        f"the run's outcome {summary['outcome']}"
    )
    # the soak judges the bench (frames, deadlines, memory); the controller's tracking verdict
    # is printed above: a slow ramp of a long soak may fail the DUT's final-error limit
    return ok and lost == 0 and missed == 0 and summary["outcome"] != "error"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="run length (default 10)")
    parser.add_argument("--sample-s", type=float, default=10.0, help="RSS sampling period")
    parser.add_argument("--out", type=Path, help="folder to keep (default: a temporary one)")
    parser.add_argument("--rt", action="store_true", help="run the bench with --rt")
    parser.add_argument("--busy", type=int, default=0, help="busy-loop processes (default 0)")
    args = parser.parse_args(argv)
    if args.minutes <= 0.5:
        parser.error("--minutes must be > 0.5 (exp1's first 30 s are at 1 mm/s)")
    if args.out is not None:
        summary, samples = run(args.minutes, args.out, args.sample_s, rt=args.rt, busy=args.busy)
        return 0 if report(summary, samples, 60.0 * args.minutes) else 1
    with tempfile.TemporaryDirectory(prefix="soak_") as tmp:
        summary, samples = run(args.minutes, Path(tmp), args.sample_s, rt=args.rt, busy=args.busy)
        return 0 if report(summary, samples, 60.0 * args.minutes) else 1


if __name__ == "__main__":
    sys.exit(main())
