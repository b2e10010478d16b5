"""Latency and throughput of the ``zenoh`` CAN bus between two OS processes, against python-can's
``virtual`` bus (one process, two threads) measured in the same run; and what authentication
costs: the same two processes on a bench-style private mesh (user/password, access control,
sender binding) against an endpoint given by hand (no authentication), plus session open times.

    python benchmarks/bus_latency.py [--frames 3000] [--burst 50000] [--opens 10]

Method:
- one-way latency: the sender paces frames at 1 kHz (sleep, then spin for the last 0.3 ms) and
  puts ``time.perf_counter_ns()`` (CLOCK_MONOTONIC on Linux, shared by all processes) in the
  8 data bytes; the receiver subtracts it from ``perf_counter_ns()`` right after ``bus.recv()``
  returns, so python-can's receive path is included. The first 200 frames are warm-up.
- throughput: the sender sends ``--burst`` frames back to back (congestion control BLOCK), each
  with a sequence number; the receiver counts gaps (losses) and reports frames per second from
  the first send to the last receipt.
- open time: ``ZenohBus(...)`` construction until it returns, median and max of ``--opens``.
Targets: p50 <= 200 us, p99 <= 1 ms at 1 kHz; >= 10000 frames/s with none lost.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import can

from protocol.interfaces.zenoh.mesh import free_loopback_endpoint

LAT_ID, BURST_ID, END_ID = 0x180, 0x200, 0x7FF  # ids the DBC does not define: nobody owns them
WARMUP = 200
PERIOD_NS = 1_000_000


@dataclass(frozen=True)
class Result:
    p50_us: float
    p99_us: float
    max_us: float
    scored: int
    burst_fps: float
    burst_lost: int
    burst_sent: int


def receive(bus: can.BusABC, frames: int, burst: int) -> dict[str, Any]:
    """Receiver side: collect latencies, then count the burst; stop at the END frame."""
    latencies_ns: list[int] = []
    expected_seq, lost, got, first_ns, last_ns = 0, 0, 0, 0, 0
    while True:
        msg = bus.recv(30.0)
        now = time.perf_counter_ns()
        if msg is None:
            raise SystemExit("receiver: no frame for 30 s")
        if msg.arbitration_id == LAT_ID:
            latencies_ns.append(now - struct.unpack("<Q", msg.data)[0])
        elif msg.arbitration_id == BURST_ID:
            (seq,) = struct.unpack_from("<I", msg.data)
            lost += seq - expected_seq
            expected_seq = seq + 1
            got += 1
            last_ns = now
        elif msg.arbitration_id == END_ID:
            first_ns = struct.unpack("<Q", msg.data)[0]
            lost += burst - expected_seq  # frames missing at the end of the burst
            break
    return {
        "latencies_ns": latencies_ns[WARMUP:frames],
        "lost": lost,
        "got": got,
        "first_ns": first_ns,
        "last_ns": last_ns,
    }


def send(bus: can.BusABC, frames: int, burst: int) -> int:
    """Sender side; returns the perf_counter_ns of the first burst frame."""
    deadline = time.perf_counter_ns() + PERIOD_NS
    for _ in range(frames):
        while (ahead := deadline - time.perf_counter_ns()) > 300_000:
            time.sleep((ahead - 300_000) / 1e9)
        while time.perf_counter_ns() < deadline:
            pass
        bus.send(
            can.Message(
                arbitration_id=LAT_ID,
                is_extended_id=False,
                data=struct.pack("<Q", time.perf_counter_ns()),
            )
        )
        deadline += PERIOD_NS
    first_ns = time.perf_counter_ns()
    for seq in range(burst):
        bus.send(
            can.Message(
                arbitration_id=BURST_ID, is_extended_id=False, data=struct.pack("<II", seq, 0)
            )
        )
    bus.send(
        can.Message(arbitration_id=END_ID, is_extended_id=False, data=struct.pack("<Q", first_ns))
    )
    return first_ns


def summarize(rx: dict[str, Any], burst: int) -> Result:
    lat_us = sorted(x / 1e3 for x in rx["latencies_ns"])
    p99 = lat_us[min(len(lat_us) - 1, int(0.99 * len(lat_us)))]
    span_s = (rx["last_ns"] - rx["first_ns"]) / 1e9
    return Result(
        p50_us=statistics.median(lat_us),
        p99_us=p99,
        max_us=lat_us[-1],
        scored=len(lat_us),
        burst_fps=rx["got"] / span_s if span_s > 0 else 0.0,
        burst_lost=rx["lost"],
        burst_sent=burst,
    )


def run_virtual(frames: int, burst: int) -> Result:
    channel = f"bench_{time.monotonic_ns()}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx_bus = can.Bus(interface="virtual", channel=channel)
    out: dict[str, Any] = {}
    thread = threading.Thread(target=lambda: out.update(receive(rx_bus, frames, burst)))
    thread.start()
    send(tx, frames, burst)
    thread.join()
    tx.shutdown()
    rx_bus.shutdown()
    return summarize(out, burst)


def _bus_kwargs(where: str) -> dict[str, Any]:
    """``where`` is an endpoint (no authentication) or ``mesh:<channel>`` (private mesh)."""
    if where.startswith("mesh:"):
        return {"channel": where.removeprefix("mesh:")}
    return {"channel": "bench", "connect": where}


def run_zenoh(frames: int, burst: int, mesh: bool) -> Result:
    where = f"mesh:lat_{os.getpid()}_{time.monotonic_ns()}" if mesh else free_loopback_endpoint()
    child = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--receiver",
            where,
            "--frames",
            str(frames),
            "--burst",
            str(burst),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdout is not None
    if child.stdout.readline().strip() != "READY":
        raise SystemExit("receiver process did not start")
    with can.Bus(interface="zenoh", **_bus_kwargs(where)) as tx:
        if not tx.wait_for_peers(1, 20.0):  # type: ignore[attr-defined]
            raise SystemExit("receiver process not reachable")
        send(tx, frames, burst)
        out = json.loads(child.stdout.readline())
    child.wait(30)
    return summarize(out, burst)


def receiver_main(where: str, frames: int, burst: int) -> None:
    """The receiving process; on a mesh it plays the bench (it makes the mesh and is its hub)
    and the sender joins as a tool."""
    from protocol.bus import make_run_mesh

    run_mesh = None
    if where.startswith("mesh:"):
        run_mesh = make_run_mesh(
            f"zenoh:{where.removeprefix('mesh:')}",
            roster=("bench", "rig", "controller"),
            started=(),
        )
    try:
        with can.Bus(interface="zenoh", **_bus_kwargs(where)) as bus:
            print("READY", flush=True)
            out = receive(bus, frames, burst)
            print(json.dumps(out), flush=True)
    finally:
        if run_mesh is not None:
            run_mesh.close()


def open_times(opens: int) -> dict[str, tuple[float, float]]:
    """Median and max open time (ms) of a hub and of a client, with and without auth."""
    from protocol.bus import make_run_mesh
    from protocol.interfaces.zenoh.bus import ZenohBus

    samples: dict[str, list[float]] = {
        k: []
        for k in (
            "hub, endpoint given (no auth)",
            "client, endpoint given (no auth)",
            "hub, private mesh (auth + ACL)",
            "client, private mesh (auth)",
        )
    }
    for i in range(opens):
        endpoint = free_loopback_endpoint()
        t0 = time.perf_counter()
        hub = ZenohBus("open", connect=endpoint)
        t1 = time.perf_counter()
        client = ZenohBus("open", connect=endpoint)
        t2 = time.perf_counter()
        samples["hub, endpoint given (no auth)"].append((t1 - t0) * 1e3)
        samples["client, endpoint given (no auth)"].append((t2 - t1) * 1e3)
        client.shutdown()
        hub.shutdown()
        channel = f"open_{os.getpid()}_{i}"
        run_mesh = make_run_mesh(f"zenoh:{channel}", roster=("bench",), started=())
        assert run_mesh is not None
        t0 = time.perf_counter()
        hub = ZenohBus(channel)
        t1 = time.perf_counter()
        hub.shutdown()
        run_mesh.close()
        samples["hub, private mesh (auth + ACL)"].append((t1 - t0) * 1e3)
        channel = f"open_{os.getpid()}_{i}_c"
        with ZenohBus(channel) as adhoc_hub:  # an ad-hoc mesh; the client authenticates
            t0 = time.perf_counter()
            client = ZenohBus(channel)
            t1 = time.perf_counter()
            assert client.mode == "client" and adhoc_hub.mode == "router"
            client.shutdown()
        samples["client, private mesh (auth)"].append((t1 - t0) * 1e3)
    return {k: (statistics.median(v), max(v)) for k, v in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000, help="1 kHz frames (>= 400)")
    parser.add_argument("--burst", type=int, default=50000, help="back-to-back frames")
    parser.add_argument("--opens", type=int, default=10, help="sessions opened per kind")
    parser.add_argument("--receiver", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.receiver:
        receiver_main(args.receiver, args.frames, args.burst)
        return
    load_before = os.getloadavg()[0]
    virtual = run_virtual(args.frames, args.burst)
    zenoh_result = run_zenoh(args.frames, args.burst, mesh=False)
    auth_result = run_zenoh(args.frames, args.burst, mesh=True)
    print(
        f"1 kHz one-way latency ({zenoh_result.scored} frames scored after {WARMUP} warm-up; "
        "perf_counter_ns in the payload, CLOCK_MONOTONIC):"
    )
    print(f"{'bus':<36}{'p50 us':>10}{'p99 us':>10}{'max us':>10}{'frames/s':>12}{'lost':>8}")
    for name, r in (
        ("virtual (1 process, 2 thr)", virtual),
        ("zenoh, endpoint given (no auth)", zenoh_result),
        ("zenoh, private mesh (auth+ACL)", auth_result),
    ):
        print(
            f"{name:<36}{r.p50_us:>10.1f}{r.p99_us:>10.1f}{r.max_us:>10.1f}"
            f"{r.burst_fps:>12.0f}{r.burst_lost:>8d}"
        )
    print(
        f"ratios private mesh / no auth: p50 x{auth_result.p50_us / zenoh_result.p50_us:.2f}, "
        f"p99 x{auth_result.p99_us / zenoh_result.p99_us:.2f}, "
        f"throughput x{auth_result.burst_fps / zenoh_result.burst_fps:.2f}"
    )
    print(f"session open time over {args.opens} opens (median / max ms):")
    for name, (med, worst) in open_times(args.opens).items():
        print(f"  {name:<36}{med:>8.1f} /{worst:>8.1f}")
    print(
        f"ratios zenoh/virtual: p50 x{zenoh_result.p50_us / virtual.p50_us:.1f}, "
        f"p99 x{zenoh_result.p99_us / virtual.p99_us:.1f}, "
        f"throughput x{zenoh_result.burst_fps / virtual.burst_fps:.2f}"
    )
    print(
        f"load average before/after: {load_before:.2f} / {os.getloadavg()[0]:.2f} "
        f"on {os.cpu_count()} CPUs (other work on the machine inflates both buses alike)"
    )
    ok = (
        zenoh_result.p50_us <= 200
        and zenoh_result.p99_us <= 1000
        and zenoh_result.burst_fps >= 10000
        and zenoh_result.burst_lost == 0
    )
    print(
        f"targets (p50 <= 200 us, p99 <= 1000 us, >= 10000 frames/s, 0 lost): "
        f"{'met' if ok else 'NOT met'}"
    )


if __name__ == "__main__":
    main()
