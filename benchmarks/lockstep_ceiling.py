"""How fast a lockstep over zenoh can go on this machine: a step's critical path doing no work.

    python benchmarks/lockstep_ceiling.py [--steps 3000] [--repeat 3] [--no-run]
                                          [--zenoh-config FILE]

Method: three OS processes on one zenoh mesh in a bench run's topology (the bench's bus is the
hub, a zenoh router on a loopback port; the rig and the controller are its clients) relay one
frame along a lockstep step's critical path and do nothing else:

    bench: BenchSync(k) -> rig: on receipt, RigFeedback(k) -> hub -> controller: on receipt,
    ThrustCmd(k) -> bench: on receipt, BenchSync(k + 1)

That is four zenoh links and three hand-overs from zenoh's thread to a receiving one a step, as in
a real step (``docs/benchmarks.md``, "where a step goes"), without the codec, E2E, the plant, the
law, the recorder or the evidence: each process only calls ``bus.recv()`` and ``bus.send()`` of
:class:`~protocol.interfaces.zenoh.bus.ZenohBus`, with python-can messages of the DBC's ids and
8 bytes carrying ``k``. The mesh is the endpoint-given kind (no authentication; the private mesh
of a bench run has the same p50 within 10 %, ``benchmarks/bus_latency.py``). The first 200 steps
are warm-up. Steps per second times the 80 ms period of exp1 is the real-time factor that no
three-process lockstep over this transport can pass on this machine: the ceiling.

Beside it, in the same run (interleaved ``--repeat`` times, medians): the real ``bench run exp1``
over zenoh (``lugre-tuned``, rrd) at ``--diag-every`` 1 and 10, and its share of the ceiling.
``--no-run`` measures the ceiling alone.

The chain also runs from idle (``--idle-steps``, 0 to leave it out): the same steps with a 70 ms
pause before each, as a realtime run's nodes sleep between two 80 ms steps. Each process then
wakes from idle, and the step it takes is the floor of a realtime run's command latency over
zenoh on this machine.

``--zenoh-config FILE`` measures a transport configuration against the default one: a zenoh
configuration file (JSON5) for the three sessions of a second chain, run beside the first in each
repetition (``zenoh.Config.from_file``; the bus applies its loopback and no-scouting keys on top,
as for the bus option ``config=``). For example ``{transport: {unicast: {lowlatency: true, qos:
{enabled: false}}}}``, zenoh's low-latency transport.
"""

from __future__ import annotations

import os

os.environ["CI"] = "1"  # before anything imports rerun

import argparse
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can

from protocol.dbc import load

DB = load()
SYNC_ID = DB.frame_id("BenchSync")
FEEDBACK_ID = DB.frame_id("RigFeedback")
THRUST_ID = DB.frame_id("ThrustCmd")
END_ID = 0x7FF  # not in the DBC: ends the relays
RELAYS = {"rig": (SYNC_ID, FEEDBACK_ID), "controller": (FEEDBACK_ID, THRUST_ID)}  # in -> out
WARMUP = 200
PERIOD_S = 0.08  # exp1's step
TARGET_RTF_ZENOH = 100.0
IDLE_S = 0.07  # a realtime run's nodes sleep about this long between two 80 ms steps
IDLE_WARMUP = 20


def relay_main(role: str, endpoint: str, config: str | None) -> None:
    """A node's process: answer each frame of its input id with one frame of its output id."""
    from protocol.interfaces.zenoh.bus import ZenohBus

    in_id, out_id = RELAYS[role]
    with ZenohBus("ceiling", connect=endpoint, config=config) as bus:
        print("READY", flush=True)
        cpu0 = time.process_time()
        while True:
            msg = bus.recv(30.0)
            if msg is None:
                raise SystemExit(f"{role} relay: no frame for 30 s")
            if msg.arbitration_id == END_ID:
                print(time.process_time() - cpu0, flush=True)  # CPU s of the chain, all threads
                return
            if msg.arbitration_id == in_id:
                bus.send(can.Message(arbitration_id=out_id, is_extended_id=False, data=msg.data))


def ceiling(
    steps: int, idle_s: float = 0.0, warmup: int = WARMUP, config: str | None = None
) -> dict[str, float]:
    """Step times of the no-work relay chain: the bench's side of the three processes.

    :param idle_s: a pause before each step (not timed): 0 is lockstep, back to back; about
        70 ms is a realtime run's idle time between its 80 ms steps.
    :param config: a zenoh configuration file of the three sessions (``None``: the default).
    """
    from protocol.interfaces.zenoh.bus import ZenohBus
    from protocol.interfaces.zenoh.mesh import free_loopback_endpoint

    endpoint = free_loopback_endpoint()
    relay_config = [] if config is None else ["--relay-config", config]
    with ZenohBus("ceiling", connect=endpoint, config=config) as bus:  # the first: the hub
        assert bus.mode == "router", bus.mode
        children = [
            subprocess.Popen(
                [sys.executable, __file__, "--relay", role, endpoint, *relay_config],
                stdout=subprocess.PIPE,
                text=True,
            )
            for role in RELAYS
        ]
        try:
            for child in children:
                assert child.stdout is not None
                if child.stdout.readline().strip() != "READY":
                    raise SystemExit("a relay process did not start")
            if not bus.wait_for_peers(len(children), 20.0):
                raise SystemExit("the relay processes are not reachable")
            step_ns: list[int] = []
            cpu0 = time.process_time()
            for k in range(warmup + steps):
                if idle_s:
                    time.sleep(idle_s)
                t0 = time.perf_counter_ns()
                data = struct.pack("<Q", k)
                bus.send(can.Message(arbitration_id=SYNC_ID, is_extended_id=False, data=data))
                while True:  # the hub also receives RigFeedback, as the bench does
                    msg = bus.recv(30.0)
                    if msg is None:
                        raise SystemExit(f"no ThrustCmd for step {k} within 30 s")
                    if msg.arbitration_id == THRUST_ID and bytes(msg.data) == data:
                        break
                if k >= warmup:
                    step_ns.append(time.perf_counter_ns() - t0)
            bench_cpu_s = time.process_time() - cpu0
            bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False, data=bytes(8)))
            node_cpu_s = 0.0
            for child in children:
                assert child.stdout is not None
                node_cpu_s += float(child.stdout.readline())
                child.wait(30)
        finally:
            for child in children:
                if child.poll() is None:
                    child.kill()
                    child.wait()
    mean_us = statistics.fmean(step_ns) / 1e3
    chain = warmup + steps
    return {
        "bench_cpu_us": bench_cpu_s * 1e6 / chain,
        "node_cpu_us": node_cpu_s * 1e6 / chain,
        "p50_us": statistics.median(step_ns) / 1e3,
        "mean_us": mean_us,
        "rtf": PERIOD_S * 1e6 / mean_us,
    }


def bench_run(diag_every: int, tmp: Path) -> float:
    """Real-time factor of a real ``bench run exp1`` over zenoh (three processes, rrd), run as
    ``benchmarks/zenoh_lockstep.py`` runs it."""
    from bench.scenario.load import load_scenario
    from benchmarks.zenoh_lockstep import run_once

    return float(run_once(load_scenario("exp1"), tmp, "", diag_every)["realtime_factor"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed steps of the relay chain")
    parser.add_argument("--repeat", type=int, default=3, help="interleaved repetitions")
    parser.add_argument("--no-run", action="store_true", help="the ceiling only")
    parser.add_argument(
        "--idle-steps",
        type=int,
        default=200,
        help="steps of the chain from idle, as in realtime (70 ms pause before each; 0: none)",
    )
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a zenoh configuration file: its chain runs beside the default one, compared",
    )
    parser.add_argument("--relay", nargs=2, metavar=("ROLE", "ENDPOINT"), help=argparse.SUPPRESS)
    parser.add_argument("--relay-config", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.relay:
        relay_main(*args.relay, args.relay_config)
        return
    if args.steps < 100 or args.repeat < 1 or args.idle_steps < 0:
        parser.error("--steps must be >= 100, --repeat >= 1 and --idle-steps >= 0")
    if args.zenoh_config is not None:
        from protocol.errors import ConfigError
        from protocol.interfaces.zenoh.config import load_file

        try:
            load_file(args.zenoh_config)
        except ConfigError as exc:
            parser.error(f"--zenoh-config: {exc}")
    load_before = os.getloadavg()[0]
    ceilings: list[dict[str, float]] = []
    configured: list[dict[str, float]] = []  # the chain with --zenoh-config
    idle: list[dict[str, float]] = []
    runs: dict[int, list[float]] = {1: [], 10: []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):  # interleaved: a slow moment of the machine hits every case
            ceilings.append(ceiling(args.steps))
            if args.zenoh_config is not None:
                configured.append(ceiling(args.steps, config=args.zenoh_config))
            if args.idle_steps:
                idle.append(ceiling(args.idle_steps, IDLE_S, IDLE_WARMUP))
            if not args.no_run:
                for n, rtfs in runs.items():
                    rtfs.append(bench_run(n, Path(tmp)))
    p50 = statistics.median(c["p50_us"] for c in ceilings)
    mean = statistics.median(c["mean_us"] for c in ceilings)
    rtf = statistics.median(c["rtf"] for c in ceilings)
    bench_cpu = statistics.median(c["bench_cpu_us"] for c in ceilings)
    node_cpu = statistics.median(c["node_cpu_us"] for c in ceilings)
    print(
        f"no-work lockstep chain over zenoh (bench hub + rig and controller clients, 3 processes, "
        f"4 links a step), {args.steps} steps after {WARMUP} warm-up, median of {args.repeat}:"
    )
    print(f"  step p50 {p50:.0f} us, mean {mean:.0f} us -> ceiling x{rtf:.1f} real time")
    print(
        f"  CPU a step (all threads): bench {bench_cpu:.0f} us, rig + controller {node_cpu:.0f} us"
    )
    each = ", ".join(f"x{c['rtf']:.1f}" for c in ceilings)
    print(f"  per run: {each}")
    if configured:
        c_p50 = statistics.median(c["p50_us"] for c in configured)
        c_rtf = statistics.median(c["rtf"] for c in configured)
        c_cpu = statistics.median(c["bench_cpu_us"] + c["node_cpu_us"] for c in configured)
        c_each = ", ".join(f"x{c['rtf']:.1f}" for c in configured)
        print(
            f"the same chain with --zenoh-config {args.zenoh_config}: step p50 {c_p50:.0f} us "
            f"(x{c_p50 / p50:.2f} the default's), ceiling x{c_rtf:.1f} (runs {c_each}), "
            f"CPU a step {c_cpu:.0f} us against {bench_cpu + node_cpu:.0f} us"
        )
    for n, rtfs in runs.items():
        if rtfs:
            med = statistics.median(rtfs)
            print(
                f"bench run exp1 over zenoh, --diag-every {n}: x{med:.1f} "
                f"(runs {', '.join(f'x{r:.1f}' for r in rtfs)}), {100 * med / rtf:.0f} % of "
                "the ceiling"
            )
    if idle:
        idle_p50 = statistics.median(c["p50_us"] for c in idle)
        print(
            f"the same chain from idle ({IDLE_S * 1e3:.0f} ms pause before each step, as between "
            f"realtime steps; {args.idle_steps} steps after {IDLE_WARMUP}): step p50 "
            f"{idle_p50:.0f} us, mean {statistics.median(c['mean_us'] for c in idle):.0f} us, "
            f"x{idle_p50 / p50:.2f} the back-to-back step; CPU a step: bench "
            f"{statistics.median(c['bench_cpu_us'] for c in idle):.0f} us, rig + controller "
            f"{statistics.median(c['node_cpu_us'] for c in idle):.0f} us (the floor of a "
            "realtime run's command latency over zenoh)"
        )
    verdict = "MET" if rtf >= TARGET_RTF_ZENOH else "NOT MET"
    print(
        f"a lockstep doing no work reaches x{TARGET_RTF_ZENOH:.0f} on this machine: {verdict} "
        f"(x{rtf:.1f}); load average before/after: {load_before:.2f} / {os.getloadavg()[0]:.2f} "
        f"on {os.cpu_count()} CPUs"
    )


if __name__ == "__main__":
    main()
