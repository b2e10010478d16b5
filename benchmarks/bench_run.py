"""Speed and timing of a whole ``bench run exp1``: in-process (one thread) beside threads and zenoh.

    python benchmarks/bench_run.py [--repeat 3] [--realtime-s 20] [--no-realtime] [--no-profile]
                                   [--diag-every 1]

Method (every figure beside a baseline measured in this same run, ratios quoted):
- lockstep, ``--repeat`` times each, interleaved, median reported: exp1 (controller lugre-tuned)
  on ``virtual`` with the synchronous switchboard (bench, rig and controller in one thread, frames
  handed over by function call), with the rerun recording and without it (``record_rrd=False``:
  the CAN log, the decoding and the metrics stay, only ``run.rrd`` goes); the baseline: the same
  on ``virtual`` with the nodes in threads (``RunOptions(node_threads=True)``, python-can's virtual
  bus between three threads); and over ``zenoh:bm_<random>`` (bench, rig emulator and controller
  as three OS processes) with and without the recording. Wall time is ``summary.wall_s`` (start of
  the nodes to the last file closed); the real-time factor is ``summary.realtime_factor``
  (simulated time over the wall time of the step loop, start-up excluded).
- recorder cost: the time spent inside the recorder's calls (``frame``, ``step_done``,
  ``derived``, ``event`` in the step loop; its construction and ``close`` apart, as a fixed cost),
  timed around each call in the bench's process, as a share of the loop's wall time: the whole
  recorder (CAN log, decoding, series, rerun) and its rerun part (the rrd run's figure minus the
  no-rrd run's); beside it the loop times with and without rrd. In one thread the timed figure is
  exact; with threads a call's time can include theirs.
- realtime: one run of exp1 shortened to ``--realtime-s`` seconds over zenoh and over virtual
  (threads: realtime keeps them); p50 / p99 / max of the sync jitter (BenchSync sent vs its 80 ms
  slot) and of the command latency (BenchSync(k) sent to ThrustCmd(k) received).
- a cProfile of one synchronous in-process run without the recorder (one thread: the profile is
  the whole run), top entries by tottime and the project's functions by cumulative time.
Targets: >= 1000x real time in-process with the recorder (aim 2000x), >= 100x over zenoh, the
recorder (rerun) adding <= 5 % to the step loop, realtime p99 sync jitter and command latency
<= 2 ms.

Length: one command measuring every case side by side, as the benchmarks do.
"""

from __future__ import annotations

import os

os.environ["CI"] = "1"  # before anything imports rerun

import argparse
import cProfile
import dataclasses
import io
import pstats
import resource
import statistics
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.record import recorder as recorder_mod
from bench.run.runner import RunOptions, run_scenario
from bench.scenario.load import Scenario, load_scenario

TARGET_RTF_ZENOH = 100.0
TARGET_RTF_VIRTUAL = 1000.0
TARGET_RECORDER_PCT = 5.0
RECORDER_CALLS = ("__init__", "frame", "step_done", "derived", "event", "close")
TARGET_P99_MS = 2.0
LOOP_FUNCTIONS = frozenset(
    {"main", "run", "execute", "run_scenario", "_run", "_step", "_wait_lockstep", "_settle"}
)
CONTROLLER = "lugre-tuned"  # holds exp1 on the lab rig: every run passes
DIAG_EVERY = [1]  # --diag-every of every run (frames a step: 18 at 1, about 6 at 1000)


def _met(ok: bool) -> str:
    return "MET" if ok else "NOT MET"


class _RecorderClock:
    """Seconds spent inside each of the recorder's methods (bench process), while installed."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = dict.fromkeys(RECORDER_CALLS, 0.0)
        self._saved: dict[str, Any] = {}

    def __enter__(self) -> _RecorderClock:
        cls = recorder_mod.Recorder
        for name in RECORDER_CALLS:
            original = getattr(cls, name)
            self._saved[name] = original
            setattr(cls, name, self._timed(name, original))
        return self

    def __exit__(self, *exc: object) -> None:
        for name, original in self._saved.items():
            setattr(recorder_mod.Recorder, name, original)

    def _timed(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - t0

        return timed


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that ended (the node processes)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _outcome(s: dict[str, Any]) -> str:
    return str(s.get("outcome", s.get("verdict")))


def _run(
    scenario: Scenario,
    tmp: Path,
    *,
    bus: str,
    mode: str = "lockstep",
    rrd: bool = True,
    threads: bool = False,
) -> dict[str, Any]:
    if bus == "zenoh":
        bus = f"zenoh:bm_{uuid.uuid4().hex[:10]}"  # a channel of its own: no cross-talk
    out = tmp / uuid.uuid4().hex[:8]
    options = RunOptions(
        controller=CONTROLLER,
        bus=bus,
        mode=mode,
        out=out,
        record_rrd=rrd,
        node_threads=threads,
        diag_every=DIAG_EVERY[0],
    )
    cpu0 = _cpu_s()
    with _RecorderClock() as clock:
        result = run_scenario(scenario, options)
    s = dict(result.summary)
    s["cpu_s"] = _cpu_s() - cpu0  # the whole run: this process and the node processes
    fixed = ("__init__", "close")
    s["recorder_fixed_s"] = sum(clock.seconds[k] for k in fixed)
    s["recorder_loop_s"] = sum(v for k, v in clock.seconds.items() if k not in fixed)
    if _outcome(s) != "pass" or s["frames"]["missed_steps"]:
        print(
            f"  warning: {bus} {mode} rrd={rrd}: outcome {_outcome(s)}, "
            f"{s['frames']['missed_steps']} missed steps, "
            f"reasons {s.get('reasons', s.get('failures'))}"
        )
    return s


SYNC, SYNC_NO_RRD, THREADS = (
    "in-process, 1 thread, rrd",
    "in-process, 1 thread, no rrd",
    ("in-process, 3 threads, rrd"),
)
ZENOH, ZENOH_NO_RRD = "zenoh, 3 processes, rrd", "zenoh, 3 processes, no rrd"
CASES = {  # name: (bus, rrd, node threads)
    SYNC: ("virtual", True, False),
    SYNC_NO_RRD: ("virtual", False, False),
    THREADS: ("virtual", True, True),
    ZENOH: ("zenoh", True, False),
    ZENOH_NO_RRD: ("zenoh", False, False),
}
KEYS = (
    "wall_s",
    "loop_wall_s",
    "realtime_factor",
    "recorder_loop_s",
    "recorder_fixed_s",
    "loop_cpu_s",
    "cpu_s",
)


def lockstep(scenario: Scenario, tmp: Path, repeat: int) -> dict[str, dict[str, float]]:
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in CASES}
    for _ in range(repeat):  # interleaved, so that a slow moment of the machine hits every case
        for name, (bus, rrd, threads) in CASES.items():
            runs[name].append(_run(scenario, tmp, bus=bus, rrd=rrd, threads=threads))
    med: dict[str, dict[str, float]] = {}
    for name, summaries in runs.items():
        med[name] = {key: statistics.median(float(s[key]) for s in summaries) for key in KEYS}
        med[name]["loop_pct"] = statistics.median(
            100.0 * s["recorder_loop_s"] / s["loop_wall_s"] for s in summaries
        )
        med[name]["final_error_mm"] = summaries[-1]["metrics"]["final_error_mm"]
        med[name]["frames"] = summaries[-1]["frames"]["logged"]
    print(
        f"lockstep: {scenario.name} with {CONTROLLER}, {scenario.duration_s:.0f} s simulated "
        f"({scenario.steps + 1} steps), median of {repeat}; recorder = time inside the "
        "recorder's calls in the step loop (fixed: its start and close)"
    )
    print(
        f"  {'case':30s} {'wall_s':>8s} {'loop_s':>8s} {'x real time':>12s} "
        f"{'recorder':>9s} {'% of loop':>10s} {'fixed s':>8s} {'frames':>7s} {'final e mm':>11s}"
    )
    for name, m in med.items():
        print(
            f"  {name:30s} {m['wall_s']:8.3f} {m['loop_wall_s']:8.3f} "
            f"{m['realtime_factor']:12.1f} {m['recorder_loop_s']:9.3f} {m['loop_pct']:10.1f} "
            f"{m['recorder_fixed_s']:8.3f} {m['frames']:7.0f} {m['final_error_mm']:11.5f}"
        )
    sim_s = scenario.steps * scenario.period_s
    print(
        "  CPU time (machine load aside): loop = the bench process in the step loop (in-process:"
        " the nodes too); run = the whole run, node processes included"
    )
    print(f"  {'case':30s} {'loop cpu s':>10s} {'x per CPU s':>12s} {'run cpu s':>10s}")
    for name, m in med.items():
        per_cpu = (
            f"{sim_s / m['loop_cpu_s']:12.1f}" if name.startswith("in-process") else (f"{'-':>12s}")
        )
        print(f"  {name:30s} {m['loop_cpu_s']:10.3f} {per_cpu} {m['cpu_s']:10.3f}")
    v, vb, t, z, zb = (med[n] for n in (SYNC, SYNC_NO_RRD, THREADS, ZENOH, ZENOH_NO_RRD))
    steps = scenario.steps + 1
    print(
        f"  ratio (loop CPU, rrd): one thread needs {v['loop_cpu_s'] / t['loop_cpu_s']:.2f}x the "
        f"CPU of the threads: {v['loop_cpu_s'] / steps * 1e6:.0f} us a step against "
        f"{t['loop_cpu_s'] / steps * 1e6:.0f} us"
    )
    print(
        f"  ratio (loop, rrd): one thread is {v['realtime_factor'] / t['realtime_factor']:.2f}x "
        f"the threads and {v['realtime_factor'] / z['realtime_factor']:.2f}x zenoh; per step "
        f"{v['loop_wall_s'] / steps * 1e6:.0f} us in one thread, "
        f"{t['loop_wall_s'] / steps * 1e6:.0f} us with threads, "
        f"{z['loop_wall_s'] / steps * 1e6:.0f} us over zenoh"
    )
    pct: dict[str, float] = {}
    for bus, on, off in (("zenoh", z, zb), ("one thread", v, vb)):
        wall = (on["wall_s"] / off["wall_s"] - 1.0) * 100.0
        loop = (on["loop_wall_s"] / off["loop_wall_s"] - 1.0) * 100.0
        pct[bus] = (on["recorder_loop_s"] - off["recorder_loop_s"]) / on["loop_wall_s"] * 100.0
        fixed = on["recorder_fixed_s"] - off["recorder_fixed_s"]
        cpu = (on["loop_cpu_s"] / off["loop_cpu_s"] - 1.0) * 100.0
        print(
            f"  rerun recording, {bus}: rrd vs no rrd {wall:+.1f} % wall, {loop:+.1f} % "
            f"loop, {cpu:+.1f} % loop CPU of the bench process (rerun's own threads included); "
            f"timed {pct[bus]:.1f} % of the loop, plus {fixed:.3f} s to start and close; the "
            f"whole recorder {on['loop_pct']:.1f} % of the loop"
        )
    print(
        f"  target >= {TARGET_RTF_VIRTUAL:.0f}x in-process, rrd: x{v['realtime_factor']:.1f}  "
        f"{_met(v['realtime_factor'] >= TARGET_RTF_VIRTUAL)}"
    )
    print(
        f"  target >= {TARGET_RTF_ZENOH:.0f}x over zenoh, rrd: x{z['realtime_factor']:.1f}  "
        f"{_met(z['realtime_factor'] >= TARGET_RTF_ZENOH)}"
    )
    for bus, share in pct.items():
        print(
            f"  target rerun recording <= {TARGET_RECORDER_PCT:.0f} % of the loop, {bus}: "
            f"{share:.1f} %  {_met(share <= TARGET_RECORDER_PCT)}"
        )
    med["_recorder_pct"] = {"wall": max(pct.values())}
    return med


def realtime(scenario: Scenario, tmp: Path, duration_s: float) -> dict[str, dict[str, Any]]:
    short = dataclasses.replace(scenario, duration_s=duration_s)
    out = {
        "zenoh": _run(short, tmp, bus="zenoh", mode="realtime"),
        "virtual": _run(short, tmp, bus="virtual", mode="realtime"),  # realtime: threads
    }
    print(
        f"realtime: {scenario.name} shortened to {duration_s:.0f} s ({short.steps + 1} steps "
        f"of {short.period_s * 1e3:.0f} ms), one run each"
    )
    print(f"  {'bus':8s} {'figure':20s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}  target p99")
    for bus, s in out.items():
        for key, label in (
            ("sync_jitter_ms", "sync jitter"),
            ("command_latency_ms", "command latency"),
        ):
            t = s["timing"][key]
            ok = t["p99"] is not None and t["p99"] <= TARGET_P99_MS
            print(
                f"  {bus:8s} {label:20s} {t['p50']:8.3f} {t['p99']:8.3f} {t['max']:8.3f}  "
                f"<= {TARGET_P99_MS:.0f} ms {_met(ok)}"
            )
        print(
            f"  {bus:8s} wall {s['wall_s']:.2f} s, loop {s['loop_wall_s']:.2f} s "
            f"(x{s['realtime_factor']:.3f}), missed steps {s['frames']['missed_steps']}"
        )
    zl = out["zenoh"]["timing"]["command_latency_ms"]["p50"]
    vl = out["virtual"]["timing"]["command_latency_ms"]["p50"]
    print(f"  ratio: zenoh p50 command latency is {zl / vl:.2f}x virtual")
    return out


def profile_inprocess(scenario: Scenario, tmp: Path, top: int = 12) -> None:
    """cProfile one synchronous in-process run without the recorder; print where the time goes."""
    prof = cProfile.Profile()
    options = RunOptions(
        controller=CONTROLLER,
        bus="virtual",
        out=tmp / "profile",
        record_rrd=False,
        diag_every=DIAG_EVERY[0],
    )
    prof.enable()
    s = run_scenario(scenario, options).summary
    prof.disable()
    stats = pstats.Stats(prof, stream=io.StringIO())
    total = float(stats.total_tt)  # type: ignore[attr-defined]
    print(
        f"profile: in-process, one thread, no rrd: {s['loop_wall_s']:.2f} s loop under cProfile "
        f"(x{s['realtime_factor']:.1f}), {total:.2f} s profiled, "
        f"{s['frames']['logged']} frames ({s['frames']['logged'] / (s['steps'] or 1):.1f} a step)"
    )
    items = list(stats.stats.items())  # type: ignore[attr-defined]
    print(f"  top {top} by tottime:")
    print(f"  {'tottime s':>9s} {'share':>6s} {'calls':>9s}  function")
    for (file, line, func), (_cc, nc, tt, _ct, _callers) in sorted(
        items, key=lambda kv: kv[1][2], reverse=True
    )[:top]:
        where = f"{Path(file).name}:{line}" if line else file
        print(f"  {tt:9.3f} {100 * tt / total:5.1f}% {nc:9d}  {func} ({where})")
    repo = str(Path(__file__).resolve().parents[1])
    mine = [
        (k, v)
        for k, v in items
        if k[0].startswith(repo) and "/benchmarks/" not in k[0] and k[2] not in LOOP_FUNCTIONS
    ]
    print(f"  top {top} project functions by cumulative time (the loops left out):")
    print(f"  {'cumtime s':>9s} {'share':>6s} {'calls':>9s}  function")
    for (file, line, func), (_cc, nc, _tt, ct, _callers) in sorted(
        mine, key=lambda kv: kv[1][3], reverse=True
    )[:top]:
        rel = Path(file).relative_to(repo)
        print(f"  {ct:9.3f} {100 * ct / total:5.1f}% {nc:9d}  {func} ({rel}:{line})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="lockstep runs per case (median)")
    parser.add_argument(
        "--realtime-s",
        type=float,
        default=20.0,
        help="simulated (= wall) seconds of each realtime run",
    )
    parser.add_argument("--no-profile", action="store_true", help="skip the cProfile hint")
    parser.add_argument("--no-realtime", action="store_true", help="skip the realtime runs")
    parser.add_argument(
        "--diag-every",
        type=int,
        default=1,
        help="bench run --diag-every of every run (diagnostics and heartbeats every N steps)",
    )
    args = parser.parse_args(argv)
    if args.repeat < 1 or args.realtime_s <= 0 or args.diag_every < 1:
        print(
            f"--repeat {args.repeat} and --diag-every {args.diag_every} must be >= 1 and "
            f"--realtime-s {args.realtime_s} > 0"
        )
        return 2
    DIAG_EVERY[0] = args.diag_every
    scenario = load_scenario("exp1")
    print(
        f"bench_run: python {sys.version.split()[0]}, {os.cpu_count()} cores, "
        f"--diag-every {args.diag_every}"
    )
    with tempfile.TemporaryDirectory(prefix="bench_run_") as tmp_name:
        tmp = Path(tmp_name)
        med = lockstep(scenario, tmp, args.repeat)
        rt: dict[str, dict[str, Any]] = {}
        if not args.no_realtime:
            print()
            rt = realtime(scenario, tmp, args.realtime_s)
        virtual_rtf = med[SYNC]["realtime_factor"]
        if not args.no_profile:
            print()
            profile_inprocess(scenario, tmp)
    ok = (
        med[ZENOH]["realtime_factor"] >= TARGET_RTF_ZENOH
        and virtual_rtf >= TARGET_RTF_VIRTUAL
        and med["_recorder_pct"]["wall"] <= TARGET_RECORDER_PCT
        and all(
            (s["timing"][k]["p99"] or 1e9) <= TARGET_P99_MS
            for s in rt.values()
            for k in ("sync_jitter_ms", "command_latency_ms")
        )
    )
    print(f"\nall targets: {_met(ok)}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
