"""The node shell (protocol/node.py): the serve loop on a real python-can virtual bus, the
heartbeat builder's counters, the clip to DBC ranges, the frame-rate helpers."""

from __future__ import annotations

import math
import threading
import uuid

import can
import cantools
import pytest

from controller.cli import build as build_controller
from protocol import codec
from protocol.errors import ConfigError
from protocol.node import (
    STOP_REQUESTED,
    STOPPED_BY_BENCH,
    HeartbeatCounter,
    Node,
    SignalRanges,
    check_every,
    clip,
    heartbeat_interval_steps,
    serve,
    signal_range,
)
from rig_emulator.cli import build as build_rig

DB = codec.load()
CANTOOLS = cantools.database.load_file(str(codec.DBC_PATH))


def _bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)


def _as_node(node: Node) -> Node:
    """Both nodes satisfy the protocol (checked by mypy where tests are typed)."""
    return node


class _Echo:
    """The smallest Node: answers each frame with its data + 1 in the first byte; on_idle sends
    one hello frame; stops on id 0x7FF."""

    name = "echo"
    receives = frozenset({0x123, 0x7FF})

    def __init__(self) -> None:
        self.stopped = False
        self.idle_calls = 0
        self.frames: list[tuple[int, float]] = []

    def on_frame(self, msg: can.Message, now_s: float) -> list[can.Message]:
        self.frames.append((msg.arbitration_id, now_s))
        if msg.arbitration_id == 0x7FF:
            self.stopped = True
            return []
        return [
            can.Message(arbitration_id=0x124, data=[(msg.data[0] + 1) % 256], is_extended_id=False)
        ]

    def on_idle(self, now_s: float) -> list[can.Message]:
        self.idle_calls += 1
        if self.idle_calls == 1:
            return [can.Message(arbitration_id=0x125, data=[7], is_extended_id=False)]
        return []


def _recv(bus: can.BusABC, fid: int) -> can.Message:
    for _ in range(200):
        msg = bus.recv(timeout=5.0)
        assert msg is not None, f"no frame {fid:#x}"
        if msg.arbitration_id == fid:
            return msg
    raise AssertionError(f"no frame {fid:#x} among 200")


def test_serve_answers_frames_sends_idle_frames_and_exits_on_stop() -> None:
    channel = f"shell-{uuid.uuid4().hex}"
    node_bus, peer = _bus(channel), _bus(channel)
    node = _Echo()
    stop = threading.Event()
    result: list[str] = []
    thread = threading.Thread(
        target=lambda: result.append(serve(node_bus, node, stop, exit_on_stop=True, poll_s=0.01))
    )
    thread.start()
    try:
        assert list(_recv(peer, 0x125).data) == [7]  # on_idle before the first frame
        for value in (1, 41, 255):
            peer.send(can.Message(arbitration_id=0x123, data=[value], is_extended_id=False))
            assert list(_recv(peer, 0x124).data) == [(value + 1) % 256]
        peer.send(can.Message(arbitration_id=0x7FF, data=[0], is_extended_id=False))
        thread.join(timeout=10.0)
        assert not thread.is_alive()
        assert result == [STOPPED_BY_BENCH]
        assert [fid for fid, _ in node.frames] == [0x123, 0x123, 0x123, 0x7FF]
        assert node.idle_calls >= 5  # once before the loop, then after every frame
    finally:
        stop.set()
        thread.join(timeout=10.0)
        node_bus.shutdown()
        peer.shutdown()


class _BatchingBus(can.interfaces.virtual.VirtualBus):  # type: ignore[misc]
    """A virtual bus with the zenoh interface's ``pending`` and ``send_batch``."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel, receive_own_messages=False)
        self.batches: list[list[int]] = []

    def pending(self) -> bool:
        return not self.queue.empty()

    def send_batch(self, msgs: list[can.Message]) -> None:
        self.batches.append([m.data[0] for m in msgs])
        for m in msgs:
            self.send(m)


def test_serve_answers_the_frames_already_received_in_one_batch_in_order() -> None:
    channel = f"shell-{uuid.uuid4().hex}"
    node_bus, peer = _BatchingBus(channel), _bus(channel)
    for value in (1, 2, 3):  # all waiting before serve looks
        peer.send(can.Message(arbitration_id=0x123, data=[value], is_extended_id=False))
    node = _Echo()
    stop = threading.Event()
    thread = threading.Thread(target=lambda: serve(node_bus, node, stop, poll_s=0.01))
    thread.start()
    try:
        assert [list(_recv(peer, 0x124).data) for _ in range(3)] == [[2], [3], [4]]
        peer.send(can.Message(arbitration_id=0x123, data=[9], is_extended_id=False))
        assert list(_recv(peer, 0x124).data) == [10]  # alone: sent as a frame, no batch
        assert node_bus.batches == [[2, 3, 4]]
        assert [fid for fid, _ in node.frames] == [0x123] * 4
    finally:
        stop.set()
        thread.join(timeout=10.0)
        node_bus.shutdown()
        peer.shutdown()


def test_serve_returns_when_the_stop_event_is_set_without_exit_on_stop() -> None:
    channel = f"shell-{uuid.uuid4().hex}"
    node_bus, peer = _bus(channel), _bus(channel)
    node = _Echo()
    stop = threading.Event()
    result: list[str] = []
    thread = threading.Thread(
        target=lambda: result.append(serve(node_bus, node, stop, poll_s=0.01))
    )
    thread.start()
    try:
        peer.send(can.Message(arbitration_id=0x7FF, data=[0], is_extended_id=False))
        _recv(peer, 0x125)
        peer.send(can.Message(arbitration_id=0x123, data=[3], is_extended_id=False))
        assert list(_recv(peer, 0x124).data) == [4]  # a Stop alone does not end it
        assert node.stopped
        stop.set()
        thread.join(timeout=10.0)
        assert result == [STOP_REQUESTED]
    finally:
        stop.set()
        thread.join(timeout=10.0)
        node_bus.shutdown()
        peer.shutdown()


def test_serve_runs_the_real_rig_until_a_bench_stop(tmp_path: object) -> None:
    channel = f"shell-{uuid.uuid4().hex}"
    rig, spec = build_rig(["--rig", "lab", "--bus", f"virtual:{channel}", "--exit-on-stop"])
    assert spec == f"virtual:{channel}"
    node_bus, peer = _bus(channel), _bus(channel)
    bench, rx = codec.Transmitter(DB), codec.Receiver(DB)
    stop = threading.Event()
    result: list[str] = []
    thread = threading.Thread(
        target=lambda: result.append(serve(node_bus, rig, stop, exit_on_stop=True, poll_s=0.01))
    )
    thread.start()
    try:
        sync = {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 0, "Period": 80.0}
        peer.send(bench.message("BenchSync", sync))
        fb = rx.accept(_recv(peer, DB.frame_id("RigFeedback")))
        assert fb is not None and fb.signals["Step"] == 0 and fb.signals["RigState"] == "Running"
        peer.send(bench.message("BenchSync", {**sync, "SyncCommand": "Stop", "Step": 1}))
        thread.join(timeout=10.0)
        assert result == [STOPPED_BY_BENCH] and rig.state == "Ready" and rig.reason == "Stopped"
    finally:
        stop.set()
        thread.join(timeout=10.0)
        node_bus.shutdown()
        peer.shutdown()


def test_both_nodes_satisfy_the_node_protocol() -> None:
    rig, _ = build_rig(["--rig", "lab", "--bus", "virtual"])
    controller, bus = build_controller(["--law", "pid", "--bus", "virtual:x"])
    try:
        assert bus == "virtual:x"
        for node, name, wanted in (
            (rig, "rig", "ThrustCmd"),
            (controller, "controller", "RigFeedback"),
        ):
            n = _as_node(node)
            assert n.name == name and DB.frame_id(wanted) in n.receives
            assert DB.frame_id("BenchSync") in n.receives and not n.stopped
            assert n.on_idle(0.0)  # the first heartbeat before any sync
    finally:
        controller.close()


@pytest.mark.parametrize("name", ["Heartbeat_Bench", "Heartbeat_Rig", "Heartbeat_Controller"])
def test_heartbeat_counters_saturate_at_the_dbc_maximum_and_the_alive_counter_wraps(
    name: str,
) -> None:
    hb = HeartbeatCounter(DB, name)
    message = CANTOOLS.get_message_by_name(name)
    maxima = {s: int(message.get_signal_by_name(s).maximum) for s in hb.saturation}
    assert hb.saturation == maxima and all(v > 1000 for v in maxima.values())
    rx = codec.Receiver(DB, names=[name])
    tx = codec.Transmitter(DB)
    alive = []
    for i in range(20):
        huge = 10 * maxima["CrcErrors"] + i
        signals = hb.signals(
            "Running", "None", crc_errors=huge, counter_errors=i, rejected=maxima["RejectedFrames"]
        )
        decoded = rx.accept(tx.message(name, signals))
        assert decoded is not None, rx.stats.last_error
        assert decoded.signals["CrcErrors"] == maxima["CrcErrors"]  # saturated, not wrapped
        assert decoded.signals["CounterErrors"] == i  # below the maximum: as counted
        assert decoded.signals["RejectedFrames"] == maxima["RejectedFrames"]
        alive.append(decoded.signals["AliveCounter"])
    assert alive == [i % 16 for i in range(20)]


def test_heartbeat_message_counts_the_receivers_drops_plus_the_nodes_own() -> None:
    hb = HeartbeatCounter(DB, "Heartbeat_Rig")
    stats = codec.ReceiveStats(crc_errors=3, counter_repeats=2, malformed=1)
    msg = hb.message_for(codec.Transmitter(DB), "Ready", "None", stats, 12.5, rejected_extra=4)
    decoded = codec.Receiver(DB, names=["Heartbeat_Rig"]).accept(msg)
    assert decoded is not None
    sig = decoded.signals
    assert (sig["CrcErrors"], sig["CounterErrors"], sig["RejectedFrames"]) == (3, 2, 5)
    assert hb.sent_wall_s == 12.5 and hb.sent_state == ("Ready", "None")


def test_a_heartbeat_is_due_on_its_interval_and_at_once_on_a_new_state_or_reason() -> None:
    hb = HeartbeatCounter(DB, "Heartbeat_Controller")
    hb.signals("Running", "None", crc_errors=0, counter_errors=0, rejected=0)
    due = [k for k in range(12) if hb.due(k, 5, "Running", "None")]
    assert due == [0, 5, 10]
    assert hb.due(3, 5, "Fault", "InternalError") and hb.due(3, 5, "Running", "Stopped")


def test_heartbeat_interval_lockstep_is_n_realtime_the_dbc_cycle_time_in_periods() -> None:
    cycle_s = CANTOOLS.get_message_by_name("Heartbeat_Rig").cycle_time * 1e-3
    assert cycle_s > 0  # the DBC sets GenMsgCycleTime for the heartbeats
    args = {"message": "Heartbeat_Rig"}
    for every in (1, 5, 10):
        assert heartbeat_interval_steps(
            DB, **args, mode="Lockstep", period_s=0.08, every=every
        ) == (every)
    rt = {"mode": "Realtime", "every": 10}
    assert heartbeat_interval_steps(DB, **args, period_s=cycle_s, **rt) == 1
    assert heartbeat_interval_steps(DB, **args, period_s=cycle_s / 4, **rt) == 4
    assert heartbeat_interval_steps(DB, **args, period_s=cycle_s * 3, **rt) == 1


@pytest.mark.parametrize(
    ("message", "signal"),
    [
        ("RigFeedback", "EncoderPosition"),
        ("ThrustCmd", "ThrustPressure"),
        ("RigTruth", "LoadForce"),
    ],
)
def test_clip_holds_values_at_both_ends_of_the_dbc_range(message: str, signal: str) -> None:
    ref = CANTOOLS.get_message_by_name(message).get_signal_by_name(signal)
    lo, hi = signal_range(DB, message, signal)
    assert (lo, hi) == (float(ref.minimum), float(ref.maximum))
    ranges = SignalRanges(DB, message)
    span = hi - lo
    assert ranges.clip(signal, lo - span) == lo
    assert ranges.clip(signal, -math.inf) == lo
    assert ranges.clip(signal, hi + span) == hi
    assert ranges.clip(signal, math.inf) == hi
    mid = lo + span / 3
    assert ranges.clip(signal, mid) == mid
    assert math.isnan(clip(math.nan, (lo, hi)))  # NaN is never made a valid value here
    assert ranges.inside(signal, mid) and not ranges.inside(signal, hi + span)
    assert not ranges.inside(signal, math.nan)


@pytest.mark.parametrize("value", [0, -1, 1001, 2.0, True, "3", None])
def test_check_every_refuses_what_is_not_a_step_interval(value: object) -> None:
    with pytest.raises(ConfigError, match=r"--diag-every .*expected an integer in \[1, 1000\]"):
        check_every("--diag-every", value)
    assert check_every("--diag-every", 7) == 7
