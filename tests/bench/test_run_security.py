"""A bench run over zenoh against a process of the same user that the bench did not start.

The attacker reads the run's descriptor (it may: same user), joins the mesh with the tool
credential and floods forged commands with a valid CRC and alive counter. The rig must not
notice: its frame stream equals a clean run's, and the summary names the foreign frames.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import uuid
from pathlib import Path

import can
import psutil
import pytest

from bench.run.runner import ALONE_LISTENED, ALONE_OWN_MESH, RunOptions, run_scenario
from bench.run.wall_loop import WallClockLoop
from bench.scenario.load import load_scenario
from protocol import codec
from protocol.interfaces.zenoh import mesh as mesh_mod
from tests import support

pytestmark = pytest.mark.slow  # a zenoh run under a flood of 22 000 frames

ENV = support.env(PYTHONUNBUFFERED="1")
DB = codec.load()
RIG_FRAMES = ("RigFeedback", "RigPressures", "RigTruth")

ATTACKER = r"""
import sys, time, can
from bench.run.runner import RunOptions, run_scenario
from bench.scenario.load import load_scenario
from protocol import codec
from protocol.interfaces.zenoh import mesh as mesh_mod
channel, count = sys.argv[1], int(sys.argv[2])
deadline = time.monotonic() + 120
while mesh_mod.load(channel) is None:  # the run's mesh appears in the runtime directory
    assert time.monotonic() < deadline, "no run appeared"
    time.sleep(0.005)
bus = can.Bus(interface="zenoh", channel=channel)
print("JOINED", bus.user, bus.mode, flush=True)
sys.stdin.readline()
tx = codec.Transmitter()
t0 = time.perf_counter()
for i in range(count):
    bus.send(tx.message("ThrustCmd", {"ThrustEnable": 1, "Step": i % 65536,
                                      "ThrustPressure": 31.5, "GroupMask": 15}))
    if i % 10 == 0:
        bus.send(tx.message("BenchSync", {"RunMode": "Lockstep", "SyncCommand": "Stop",
                                          "Step": i, "Period": 80.0}))
        bus.send(can.Message(arbitration_id=0x7FF, data=b"junk", is_extended_id=False))
print("SENT", round(time.perf_counter() - t0, 3), flush=True)
bus.shutdown()
"""


def _bench(channel: str, out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench",
            "run",
            "exp1",
            "--bus",
            f"zenoh:{channel}",
            "--out",
            str(out),
            "--seed",
            "3",
            "--controller",
            "lugre-tuned",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        stdin=subprocess.DEVNULL,
    )


def _attacker(script: str, channel: str, count: int) -> subprocess.Popen[str]:
    """An attacker process of this user on ``channel``: it reports JOINED, waits for a line on
    stdin, sends ``count`` rounds of forged frames and reports SENT."""
    return subprocess.Popen(
        [sys.executable, "-c", script, channel, str(count)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )


def _rig_stream(folder: Path) -> dict[str, list[bytes]]:
    ids = {DB.frame_id(name): name for name in RIG_FRAMES}
    out: dict[str, list[bytes]] = {name: [] for name in RIG_FRAMES}
    with can.LogReader(str(folder / "can.log")) as reader:
        for msg in reader:
            if msg.arbitration_id in ids:
                out[ids[msg.arbitration_id]].append(bytes(msg.data))
    return out


def _listeners(root: int) -> set[tuple[str, int]]:
    try:
        tree = {root, *(p.pid for p in psutil.Process(root).children(recursive=True))}
    except psutil.NoSuchProcess:
        return set()
    return {
        (c.laddr.ip, c.laddr.port)
        for c in psutil.net_connections(kind="inet")
        if c.status == psutil.CONN_LISTEN and c.pid in tree
    }


def test_a_same_user_process_cannot_change_the_plant_and_is_named(tmp_path: Path) -> None:
    # the reference: the same run, unattacked, on the in-process bus (its frame streams equal a
    # zenoh run's: tests/bench/test_lockstep_evidence.py)
    clean = run_scenario(
        load_scenario("exp1"),
        RunOptions(controller="lugre-tuned", seed=3, out=tmp_path / "clean", record_rrd=False),
    )
    assert clean.outcome == "pass", clean.summary["reasons"]
    assert clean.summary["security"]["alone_on_bus"] == ALONE_LISTENED  # in-process: it listened

    channel = f"attacked_{uuid.uuid4().hex[:8]}"
    attacker = _attacker(ATTACKER, channel, 20000)
    bench = _bench(channel, tmp_path / "attacked")
    try:
        assert attacker.stdout is not None and attacker.stdin is not None
        joined = attacker.stdout.readline().split()
        assert joined == ["JOINED", "tool", "client"], (joined, attacker.stderr)
        listening = _listeners(bench.pid)  # the run is up: the attacker reached its hub
        assert listening and {ip for ip, _ in listening} == {"127.0.0.1"}, listening
        assert all(port != 7458 for _, port in listening)
        attacker.stdin.write("GO\n")
        attacker.stdin.flush()
        sent = attacker.stdout.readline()
        assert sent.startswith("SENT"), attacker.stderr
        print(f"attacker: 20000 forged ThrustCmd + 2000 BenchSync Stop in {sent.split()[1]} s")
        out, _ = bench.communicate(timeout=300)
    finally:
        for proc in (attacker, bench):
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
    summary = json.loads((tmp_path / "attacked" / "summary.json").read_text())
    if "outcome" in summary:  # the run is invalid, not the controller's fault
        assert (summary["outcome"], bench.returncode) == ("error", 3), out
    else:
        assert bench.returncode != 0, out
    # no listening for another bench on the run's own mesh: the forged BenchSync frames of a
    # same-user session were dropped as foreign (counted below), as another bench's would be
    assert summary["security"]["alone_on_bus"] == ALONE_OWN_MESH
    foreign = summary["security"]["foreign_frames"]
    assert foreign.get("ThrustCmd", 0) > 0 and foreign.get("BenchSync", 0) > 0, foreign
    assert sum(foreign.values()) <= 22000
    reasons = summary.get("reasons", summary.get("failures"))
    assert any(r.startswith("foreign frames on ThrustCmd from session tool/") for r in reasons), (
        reasons
    )
    assert summary["steps"] == 751  # one forged Stop would have ended it early
    assert _rig_stream(tmp_path / "attacked") == _rig_stream(tmp_path / "clean")
    assert mesh_mod.load(channel) is None  # the run removed its descriptor
    assert not mesh_mod.descriptor_path(channel).exists()


def test_only_a_run_without_a_mesh_of_its_own_listens_for_another_bench(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    listened: list[str | None] = []
    listen = WallClockLoop.listen_for_other_bench

    def spy(self: WallClockLoop) -> None:
        listened.append(self.channel)
        listen(self)

    monkeypatch.setattr(WallClockLoop, "listen_for_other_bench", spy)
    short = dataclasses.replace(load_scenario("exp1"), duration_s=0.8)
    shared = f"threads_{uuid.uuid4().hex[:8]}"
    own = run_scenario(short, RunOptions(bus="zenoh", out=tmp_path / "own", record_rrd=False))
    threads = run_scenario(  # python-can's virtual bus between threads: no mesh, no binding
        short,
        RunOptions(
            bus=f"virtual:{shared}", node_threads=True, out=tmp_path / "threads", record_rrd=False
        ),
    )
    assert own.summary["steps"] == threads.summary["steps"] == short.steps + 1  # every step ran
    assert listened == [shared]  # the zenoh run's own mesh started its nodes at once
    assert own.summary["security"]["alone_on_bus"] == ALONE_OWN_MESH
    assert threads.summary["security"]["alone_on_bus"] == ALONE_LISTENED


RAW_ATTACKER = r"""
import sys, time, zenoh
from protocol import codec
from protocol.interfaces.zenoh import mesh as mesh_mod
from protocol.interfaces.zenoh.config import Auth, build_config
from protocol.interfaces.zenoh.wire import encode_frame
channel, count = sys.argv[1], int(sys.argv[2])
print("WAITING", flush=True)  # imported: the run may start (it may be over before an import)
deadline = time.monotonic() + 120
while (found := mesh_mod.load(channel)) is None:
    assert time.monotonic() < deadline, "no run appeared"
    time.sleep(0.005)
cfg = build_config(mode="client", listen=[], connect=[found.endpoint], config_path=None,
                   auth=Auth(found.tool.user, found.tool.password))
tx = codec.Transmitter()
with zenoh.open(cfg) as s:
    zid = str(s.zid())
    wild = f"shield_hil/can/{channel[:-2]}$*"
    keys = {"ThrustCmd": f"{wild}/controller/{zid}", "BenchSync": f"{wild}/bench/{zid}",
            "RigFeedback": f"{wild}/rig/{zid}"}
    print("JOINED", flush=True)
    sys.stdin.readline()
    for i in range(count):
        frames = {
            "ThrustCmd": tx.message("ThrustCmd", {"ThrustEnable": 1, "Step": i % 65536,
                                                  "ThrustPressure": 31.5, "GroupMask": 15}),
            "BenchSync": tx.message("BenchSync", {"RunMode": "Lockstep", "SyncCommand": "Stop",
                                                  "Step": i, "Period": 80.0}),
            "RigFeedback": tx.message("RigFeedback", {"Step": i % 65536, "EncoderPosition": 205.0,
                                                      "RigState": "Running", "ThrustActive": 1,
                                                      "EndStopRetracted": 0, "EndStopExtended": 0}),
        }
        for name, frame in frames.items():
            s.put(keys[name], encode_frame(frame, 0.0))
        time.sleep(0.001)
print("SENT", flush=True)
"""


@pytest.mark.parametrize("mode", ["lockstep", "realtime"], ids=["lockstep", "wall-clock"])
def test_a_wildcard_key_is_nobodys_and_makes_the_run_an_error(tmp_path: Path, mode: str) -> None:
    """A raw zenoh session with the tool credential publishes forged ThrustCmd, BenchSync Stop
    and RigFeedback under ``<channel minus two>$*/<role>/<zid>`` (a key a subscriber matches):
    the plant does not move for it, the run ends ``error`` (never the DUT's ``fail``) and the
    summary names the forged frames by the key they came on."""
    channel = f"wild_{uuid.uuid4().hex[:8]}"
    scenario = tmp_path / "short.toml"  # 10 s: time to settle with its dwell, short on the wall
    exp1 = load_scenario("exp1")
    short = dataclasses.replace(exp1, duration_s=10.0, speeds=exp1.speeds[:1])
    scenario.write_text(short.to_toml())
    attacker = _attacker(RAW_ATTACKER, channel, 400)
    assert attacker.stdout is not None
    assert attacker.stdout.readline().split() == ["WAITING"], attacker.communicate()
    cmd = [sys.executable, "-m", "bench", "run", str(scenario), "--bus", f"zenoh:{channel}"]
    cmd += ["--out", str(tmp_path / "run"), "--controller", "lugre-tuned", "--no-rrd"]
    cmd += ["--no-report", "--mode", mode]
    bench = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
    )
    try:
        assert attacker.stdout is not None and attacker.stdin is not None
        joined = attacker.stdout.readline().split()
        if joined != ["JOINED"]:
            bench.kill()
            pytest.fail(
                f"the attacker never joined: {attacker.communicate()}; "
                f"the bench: {bench.communicate()}"
            )
        attacker.stdin.write("GO\n")
        attacker.stdin.flush()
        assert attacker.stdout.readline().startswith("SENT"), attacker.communicate()
        out, _ = bench.communicate(timeout=300)
    finally:
        for proc in (attacker, bench):
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert (summary["outcome"], bench.returncode) == ("error", 3), out
    foreign = summary["security"]["foreign_frames"]
    assert {"ThrustCmd", "BenchSync", "RigFeedback"} <= set(foreign), foreign
    sources = summary["security"]["foreign_sources"]
    assert any(f"{channel[:-2]}$*/controller/" in s for s in sources["ThrustCmd"]), sources
    reasons = summary["reasons"]
    # no forged Stop ended it early (on a loaded machine a wall-clock run may still end early
    # for its own overrun, named as such)
    assert summary["steps"] == 126 or (
        mode == "realtime" and any("overran" in r for r in reasons)
    ), reasons
    m = summary["metrics"]  # the forged feedback did not make the bench judge a forged track
    assert m["settle_time_s"] is not None and m["settle_time_s"] < 5.0, m
    assert m["peak_thrust_kN"] <= 801.6
