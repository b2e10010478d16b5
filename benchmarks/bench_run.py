"""Speed and timing of a whole ``bench run exp1``: zenoh (three processes) beside virtual (one).

    python benchmarks/bench_run.py [--repeat 3] [--realtime-s 20] [--no-profile]

Method (every figure beside a baseline measured in this same run, ratios quoted):
- lockstep, ``--repeat`` times each, interleaved, median reported: exp1 over ``zenoh:bm_<random>``
  (bench, rig emulator and controller as three OS processes, rerun recording on), over
  ``virtual`` (all in this process, recording on), and over ``virtual`` with ``record_rrd=False``
  (the baseline of the recorder's cost). Wall time is ``summary.wall_s`` (start of the nodes to
  the last file closed); the real-time factor is ``summary.realtime_factor`` (simulated time over
  the wall time of the step loop, start-up excluded).
- realtime: one run of exp1 shortened to ``--realtime-s`` seconds over zenoh and over virtual;
  p50 / p99 / max of the sync jitter (BenchSync sent vs its 80 ms slot) and of the command latency
  (BenchSync(k) sent to ThrustCmd(k) received), from ``summary.timing``.
- when the virtual run misses its target: a cProfile of one virtual run without the recorder,
  every thread (bench, rig, controller) profiled and merged, top entries by tottime.
Targets (the issue): >= 100x real time over zenoh, >= 1000x over virtual, the recorder adding
<= 10 % to the wall time, realtime p99 sync jitter and command latency <= 2 ms.
"""

from __future__ import annotations

import os

os.environ["CI"] = "1"  # before anything imports rerun

import argparse  # noqa: E402
import cProfile  # noqa: E402
import dataclasses  # noqa: E402
import io  # noqa: E402
import pstats  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import uuid  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.runner import RunOptions, run_scenario  # noqa: E402
from bench.scenario import Scenario, load_scenario  # noqa: E402

TARGET_RTF_ZENOH = 100.0
TARGET_RTF_VIRTUAL = 1000.0
TARGET_RECORDER_PCT = 10.0
TARGET_P99_MS = 2.0
LOOP_FUNCTIONS = ("main", "run", "execute", "run_scenario", "_step", "_pump", "wrapper")
WAIT_FUNCTIONS = ("<method 'acquire' of '_thread.lock' objects>", "<built-in method time.sleep>")


def _met(ok: bool) -> str:
    return "MET" if ok else "NOT MET"


def _run(scenario: Scenario, tmp: Path, *, bus: str, mode: str = "lockstep",
         rrd: bool = True) -> dict[str, Any]:
    if bus == "zenoh":
        bus = f"zenoh:bm_{uuid.uuid4().hex[:10]}"  # a channel of its own: no cross-talk
    out = tmp / uuid.uuid4().hex[:8]
    result = run_scenario(scenario, RunOptions(bus=bus, mode=mode, out=out, record_rrd=rrd))
    s = result.summary
    if s["verdict"] != "pass" or s["frames"]["missed_steps"]:
        print(f"  warning: {bus} {mode} rrd={rrd}: verdict {s['verdict']}, "
              f"{s['frames']['missed_steps']} missed steps, failures {s['failures']}")
    return s


def lockstep(scenario: Scenario, tmp: Path, repeat: int) -> dict[str, dict[str, float]]:
    cases = {"zenoh (3 processes, rrd)": ("zenoh", True),
             "virtual (1 process, rrd)": ("virtual", True),
             "virtual, no rrd (baseline)": ("virtual", False)}
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in cases}
    for _ in range(repeat):  # interleaved, so that a slow moment of the machine hits every case
        for name, (bus, rrd) in cases.items():
            runs[name].append(_run(scenario, tmp, bus=bus, rrd=rrd))
    med: dict[str, dict[str, float]] = {}
    for name, summaries in runs.items():
        med[name] = {key: statistics.median(float(s[key]) for s in summaries)
                     for key in ("wall_s", "loop_wall_s", "realtime_factor")}
        med[name]["final_error_mm"] = summaries[-1]["metrics"]["final_error_mm"]
    print(f"lockstep: {scenario.name}, {scenario.duration_s:.0f} s simulated "
          f"({scenario.steps + 1} steps), median of {repeat}")
    print(f"  {'case':28s} {'wall_s':>8s} {'loop_s':>8s} {'x real time':>12s} {'final e mm':>11s}")
    for name, m in med.items():
        print(f"  {name:28s} {m['wall_s']:8.3f} {m['loop_wall_s']:8.3f} "
              f"{m['realtime_factor']:12.1f} {m['final_error_mm']:11.5f}")
    z, v, b = med.values()
    print(f"  ratio: virtual is {v['realtime_factor'] / z['realtime_factor']:.2f}x zenoh "
          f"(loop); zenoh wall is {z['wall_s'] / v['wall_s']:.2f}x virtual wall")
    pct = (v["wall_s"] / b["wall_s"] - 1.0) * 100.0
    pct_loop = (v["loop_wall_s"] / b["loop_wall_s"] - 1.0) * 100.0
    print(f"  recorder cost: rrd adds {pct:+.1f} % to the wall time, {pct_loop:+.1f} % to the loop")
    print(f"  target >= {TARGET_RTF_ZENOH:.0f}x over zenoh   : x{z['realtime_factor']:.1f}  "
          f"{_met(z['realtime_factor'] >= TARGET_RTF_ZENOH)}")
    print(f"  target >= {TARGET_RTF_VIRTUAL:.0f}x over virtual: x{v['realtime_factor']:.1f}  "
          f"{_met(v['realtime_factor'] >= TARGET_RTF_VIRTUAL)}")
    print(f"  target recorder <= {TARGET_RECORDER_PCT:.0f} %    : {pct:+.1f} %  "
          f"{_met(pct <= TARGET_RECORDER_PCT)}")
    med["_recorder_pct"] = {"wall": pct, "loop": pct_loop}
    return med


def realtime(scenario: Scenario, tmp: Path, duration_s: float) -> dict[str, dict[str, Any]]:
    short = dataclasses.replace(scenario, duration_s=duration_s)
    out = {"zenoh": _run(short, tmp, bus="zenoh", mode="realtime"),
           "virtual": _run(short, tmp, bus="virtual", mode="realtime")}
    print(f"realtime: {scenario.name} shortened to {duration_s:.0f} s ({short.steps + 1} steps "
          f"of {short.period_s * 1e3:.0f} ms), one run each")
    print(f"  {'bus':8s} {'figure':20s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}  target p99")
    for bus, s in out.items():
        for key, label in (("sync_jitter_ms", "sync jitter"), ("command_latency_ms",
                                                                "command latency")):
            t = s["timing"][key]
            ok = t["p99"] is not None and t["p99"] <= TARGET_P99_MS
            print(f"  {bus:8s} {label:20s} {t['p50']:8.3f} {t['p99']:8.3f} {t['max']:8.3f}  "
                  f"<= {TARGET_P99_MS:.0f} ms {_met(ok)}")
        print(f"  {bus:8s} wall {s['wall_s']:.2f} s, loop {s['loop_wall_s']:.2f} s "
              f"(x{s['realtime_factor']:.3f}), missed steps {s['frames']['missed_steps']}")
    zl = out["zenoh"]["timing"]["command_latency_ms"]["p50"]
    vl = out["virtual"]["timing"]["command_latency_ms"]["p50"]
    print(f"  ratio: zenoh p50 command latency is {zl / vl:.2f}x virtual")
    return out


def _profiled(main: Callable[..., int], profiles: list[cProfile.Profile]) -> Callable[..., int]:
    def wrapper(*args: Any, **kwargs: Any) -> int:
        prof = cProfile.Profile()
        profiles.append(prof)
        return prof.runcall(main, *args, **kwargs)
    return wrapper


def profile_virtual(scenario: Scenario, tmp: Path, top: int = 8) -> None:
    """cProfile every thread of one virtual run without the recorder; print the top by tottime."""
    import controller.cli
    import rig_emulator.cli

    profiles: list[cProfile.Profile] = []
    saved = rig_emulator.cli.main, controller.cli.main
    rig_emulator.cli.main = _profiled(saved[0], profiles)  # type: ignore[assignment]
    controller.cli.main = _profiled(saved[1], profiles)  # type: ignore[assignment]
    bench_prof = cProfile.Profile()
    try:
        bench_prof.enable()
        s = run_scenario(scenario, RunOptions(bus="virtual", out=tmp / "profile",
                                              record_rrd=False)).summary
        bench_prof.disable()
    finally:
        rig_emulator.cli.main, controller.cli.main = saved  # type: ignore[assignment]
    names = ["bench", "rig", "controller"]
    print(f"profile: virtual, no rrd, {s['loop_wall_s']:.2f} s loop under cProfile "
          f"(x{s['realtime_factor']:.1f}); tottime summed over the 3 threads")
    stats = pstats.Stats(bench_prof, stream=io.StringIO())
    for prof in profiles:
        stats.add(prof)
    per_thread = [pstats.Stats(p, stream=io.StringIO()).total_tt for p in [bench_prof, *profiles]]
    print("  thread totals: " + ", ".join(f"{n} {t:.2f} s" for n, t in zip(names, per_thread)))
    items = stats.stats.items()  # type: ignore[attr-defined]
    waits = [(k, v) for k, v in items if k[2] in WAIT_FUNCTIONS]
    work = [(k, v) for k, v in items if k[2] not in WAIT_FUNCTIONS]
    wait_s = sum(v[2] for _, v in waits)
    work_s = sum(v[2] for _, v in work)
    print(f"  blocked in lock waits: {wait_s:.2f} s; running Python/C code: {work_s:.2f} s "
          f"(of {sum(per_thread):.2f} s thread time)")
    for (_f, _l, func), v in waits:
        callers = sorted(v[4].items(), key=lambda kv: kv[1][2], reverse=True)[:3]
        text = ", ".join(f"{Path(c[0]).name}:{c[1]} {c[2]} {cv[2]:.2f} s" for c, cv in callers)
        print(f"    {func}: {v[2]:.2f} s, from {text}")
    print(f"  top {top} by tottime, waits excluded:")
    print(f"  {'tottime s':>9s} {'calls':>9s}  function")
    for (file, line, func), (_cc, nc, tt, _ct, _callers) in sorted(
            work, key=lambda kv: kv[1][2], reverse=True)[:top]:
        where = f"{Path(file).name}:{line}" if line else file
        print(f"  {tt:9.3f} {nc:9d}  {func} ({where})")
    repo = str(Path(__file__).resolve().parents[1])
    mine = [(k, v) for k, v in work if k[0].startswith(repo) and "/benchmarks/" not in k[0]
            and k[2] not in LOOP_FUNCTIONS]
    print(f"  top {top} project functions by cumulative time (loops and waits excluded):")
    print(f"  {'cumtime s':>9s} {'calls':>9s}  function")
    for (file, line, func), (_cc, nc, _tt, ct, _callers) in sorted(
            mine, key=lambda kv: kv[1][3], reverse=True)[:top]:
        print(f"  {ct:9.3f} {nc:9d}  {func} ({Path(file).relative_to(repo)}:{line})")
    print("  (python-can's virtual bus deep-copies every frame for every receiver: deepcopy)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="lockstep runs per case (median)")
    parser.add_argument("--realtime-s", type=float, default=20.0,
                        help="simulated (= wall) seconds of each realtime run")
    parser.add_argument("--no-profile", action="store_true", help="skip the cProfile hint")
    args = parser.parse_args(argv)
    scenario = load_scenario("exp1")
    print(f"bench_run: python {sys.version.split()[0]}, {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory(prefix="bench_run_") as tmp_name:
        tmp = Path(tmp_name)
        med = lockstep(scenario, tmp, args.repeat)
        print()
        rt = realtime(scenario, tmp, args.realtime_s)
        virtual_rtf = med["virtual (1 process, rrd)"]["realtime_factor"]
        if not args.no_profile and virtual_rtf < TARGET_RTF_VIRTUAL:
            print()
            profile_virtual(scenario, tmp)
    ok = (med["zenoh (3 processes, rrd)"]["realtime_factor"] >= TARGET_RTF_ZENOH
          and virtual_rtf >= TARGET_RTF_VIRTUAL
          and med["_recorder_pct"]["wall"] <= TARGET_RECORDER_PCT
          and all((s["timing"][k]["p99"] or 1e9) <= TARGET_P99_MS
                  for s in rt.values() for k in ("sync_jitter_ms", "command_latency_ms")))
    print(f"\nall targets: {_met(ok)}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
