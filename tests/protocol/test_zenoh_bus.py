"""The python-can ``zenoh`` interface: real zenoh sessions on free loopback ports, real OS
processes.

Length: one test per documented behaviour of the interface, sharing its process fixtures.
"""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import cantools
import psutil
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol.errors import BusError, ConfigError
from protocol.interfaces.zenoh.config import zenoh_error_line
from protocol.interfaces.zenoh.wire import decode_frames, encode_frames, frame_ids
from protocol.zenoh_bus import (
    ZenohBus,
    check_endpoints,
    decode_frame,
    encode_frame,
    is_loopback_endpoint,
)

from .conftest import Child, child_env

DBC_PATH = Path(__file__).resolve().parents[2] / "protocol" / "shield_hil.dbc"

#: A bus node in its own OS process. argv[1] is a JSON file:
#: {endpoint, channel, peers, frames: [[id, hex, extended]], expect, pad}. It opens the bus
#: (on the channel's private mesh when endpoint is null),
#: prints READY, waits for `peers` other buses, sends `frames`, receives `expect` frames, prints
#: RESULT <json>, then waits for a line on stdin before it shuts down; with `pad` it sends
#: PAD_ID frames at about 1 kHz while it waits.
PAD_ID = 0x7FF
NODE = r"""
import json, sys, threading, time, can
cfg = json.load(open(sys.argv[1]))
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.readline(), stop.set()), daemon=True).start()
kw = {} if cfg["endpoint"] is None else {"connect": cfg["endpoint"]}
bus = can.Bus(interface="zenoh", channel=cfg["channel"], **kw)
print("READY", bus.zid, flush=True)
if not bus.wait_for_peers(cfg["peers"], 20.0):
    print("NOPEERS", bus.peers(), flush=True)
    sys.exit(3)
for arb_id, data, ext in cfg["frames"]:
    bus.send(can.Message(arbitration_id=arb_id, data=bytes.fromhex(data), is_extended_id=ext))
got = []
while len(got) < cfg["expect"]:
    msg = bus.recv(20.0)
    if msg is None:
        break
    got.append([msg.arbitration_id, msg.data.hex(), msg.is_extended_id, msg.timestamp])
print("RESULT", json.dumps(got), flush=True)
while cfg["pad"] and not stop.wait(0.001):
    bus.send(can.Message(arbitration_id=0x7FF, data=b"PAD", is_extended_id=False))
stop.wait()
bus.shutdown()
"""


@pytest.fixture
def start_node(
    spawn: Callable[..., Child], python: str, tmp_path: Path, endpoint: str
) -> Callable[..., Child]:
    counter = iter(range(1000))

    def _start(
        frames: list[list[object]],
        expect: int,
        peers: int,
        channel: str = "t",
        pad: bool = False,
        mesh: bool = False,
    ) -> Child:
        cfg_path = tmp_path / f"node{next(counter)}.json"
        cfg = {
            "endpoint": None if mesh else endpoint,
            "channel": channel,
            "peers": peers,
            "frames": frames,
            "expect": expect,
            "pad": pad,
        }
        cfg_path.write_text(json.dumps(cfg))
        child = spawn([python, "-c", NODE, str(cfg_path)])
        child.expect("READY")
        return child

    return _start


def result(child: Child) -> list[list[object]]:
    return json.loads(child.expect("RESULT").split(" ", 1)[1])


def seq_frames(node: int, count: int) -> list[list[object]]:
    return [[0x100 + node, struct.pack("<I", i).hex(), False] for i in range(count)]


@pytest.fixture
def open_bus_here(endpoint: str) -> Iterator[Callable[..., ZenohBus]]:
    """Open in-process ZenohBus instances (each its own zenoh session) on the test's endpoint."""
    buses: list[ZenohBus] = []

    def _open(**kwargs: object) -> ZenohBus:
        kwargs.setdefault("connect", endpoint)
        bus = ZenohBus(kwargs.pop("channel", "t"), **kwargs)  # type: ignore[arg-type]
        buses.append(bus)
        return bus

    yield _open
    for bus in buses:
        bus.shutdown()


# ---------------------------------------------------------------------------------------------
# between OS processes


def test_two_processes_every_frame_in_order(start_node: Callable[..., Child]) -> None:
    count = 3000
    receiver = start_node(frames=[], expect=count, peers=0)
    sender = start_node(frames=seq_frames(2, count), expect=0, peers=1)
    got = result(receiver)
    assert [struct.unpack("<I", bytes.fromhex(f[1]))[0] for f in got] == list(range(count))
    assert {f[0] for f in got} == {0x102}
    for child in (receiver, sender):
        child.write("EXIT")
        assert child.wait() == 0


def test_three_processes_each_sees_all_others(start_node: Callable[..., Child]) -> None:
    count = 300
    nodes = {
        n: start_node(frames=seq_frames(n, count), expect=2 * count, peers=2) for n in (1, 2, 3)
    }
    for n, child in nodes.items():
        got = result(child)
        for other in set(nodes) - {n}:
            seqs = [
                struct.unpack("<I", bytes.fromhex(f[1]))[0] for f in got if f[0] == 0x100 + other
            ]
            assert seqs == list(range(count)), f"node {n} from node {other}"
        assert all(f[0] != 0x100 + n for f in got), "own frames must not come back"
    for child in nodes.values():
        child.write("EXIT")
        assert child.wait() == 0


def _signal_value(signal: cantools.database.can.Signal, k: int) -> float:
    """The k-th of ten values spread over the signal's range, on its scale grid."""
    lo = signal.minimum if signal.minimum is not None else 0.0
    hi = signal.maximum if signal.maximum is not None else lo
    raw = round((lo + (hi - lo) * k / 9 - signal.offset) / signal.scale)
    value = raw * signal.scale + signal.offset
    if value > hi:
        value -= signal.scale
    if value < lo:
        value += signal.scale
    return value


def _logged_non_pad_lines(path: Path) -> int:
    if not path.exists():
        return 0
    return sum(
        1 for line in path.read_text().splitlines() if "#" in line and f" {PAD_ID:03X}#" not in line
    )


def test_logger_joins_a_live_channel_by_name_records_and_dbc_decodes(
    spawn: Callable[..., Child],
    python: str,
    start_node: Callable[..., Child],
    channel: str,
    tmp_path: Path,
) -> None:
    db = cantools.database.load_file(str(DBC_PATH))
    plain = [m for m in db.messages if not m.is_multiplexed()]
    assert plain, "the DBC has no plain messages to send"
    frames: list[list[object]] = []
    sent_values: list[dict[str, float]] = []
    for k in range(10):
        for message in plain:
            values = {s.name: _signal_value(s, k) for s in message.signals}
            data = db.encode_message(message.frame_id, values, strict=True)
            frames.append([message.frame_id, data.hex(), message.is_extended_frame])
            sent_values.append(values)
    log_path = tmp_path / "run.log"
    hub = spawn([python, "-m", "protocol.zenoh_hub", "--channel", channel])  # a live channel
    hub.expect("zenoh hub")
    logger = spawn(
        [python, "-m", "can.logger", "-i", "zenoh", "-c", channel, "-f", str(log_path)]
    )  # joins by name: the mesh is found in the runtime directory
    logger.expect("Connected to ZenohBus")
    sender = start_node(frames=frames, expect=0, peers=2, pad=True, channel=channel, mesh=True)
    result(sender)
    # The sender pads after the frames; once the logger's buffered writer has flushed every
    # frame to disk, the logger has certainly processed them, and SIGINT loses nothing we need.
    deadline = time.monotonic() + 30.0
    while _logged_non_pad_lines(log_path) < len(frames):
        assert time.monotonic() < deadline, "the logger never wrote the frames"
        time.sleep(0.01)
    logger.proc.send_signal(signal.SIGINT)  # SIGTERM would leave the file unfinished
    assert logger.wait() == 0
    sender.write("EXIT")
    assert sender.wait() == 0
    logged = [m for m in can.LogReader(str(log_path)) if m.arbitration_id != PAD_ID]
    assert [[m.arbitration_id, m.data.hex(), m.is_extended_id] for m in logged] == frames
    for msg, values in zip(logged, sent_values, strict=True):
        decoded = db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
        message = db.get_message_by_frame_id(msg.arbitration_id)
        for signal_ in message.signals:
            assert decoded[signal_.name] == pytest.approx(
                values[signal_.name], abs=signal_.scale / 2
            )


def test_player_replays_a_log_to_another_process_by_channel_name(
    python: str, start_node: Callable[..., Child], channel: str, tmp_path: Path
) -> None:
    log_path = tmp_path / "replay.asc"
    start = time.time()
    originals = [
        can.Message(
            timestamp=start + i * 0.001,
            arbitration_id=0x1ABCDE0 + i % 3,
            is_extended_id=True,
            data=struct.pack("<I", i),
            channel="t",
        )
        for i in range(100)
    ] + [
        can.Message(
            timestamp=start + 0.2,
            arbitration_id=0x30,
            is_extended_id=False,
            data=b"\x01\x02",
            channel="t",
        )
    ]
    with can.Logger(str(log_path)) as writer:
        for msg in originals:
            writer(msg)
    receiver = start_node(frames=[], expect=len(originals), peers=0, channel=channel, mesh=True)
    played = subprocess.run(
        [python, "-m", "can.player", "-i", "zenoh", "-c", channel, "--", str(log_path)],
        capture_output=True,
        text=True,
        timeout=60,
        env=child_env(),
    )
    assert played.returncode == 0, played.stderr
    got = result(receiver)
    assert [[f[0], f[1], f[2]] for f in got] == [
        [m.arbitration_id, m.data.hex(), m.is_extended_id] for m in originals
    ]
    receiver.write("EXIT")
    assert receiver.wait() == 0


def test_exit_without_shutdown_does_not_hang(python: str, endpoint: str) -> None:
    # A bus with a live subscriber that is receiving while the interpreter exits, plus a
    # second bus flooding it from a thread; nobody calls shutdown().
    code = f"""
import threading, can
rx = can.Bus(interface="zenoh", channel="t", connect="{endpoint}")
tx = can.Bus(interface="zenoh", channel="t", connect="{endpoint}")
rx.wait_for_peers(1, 20)
def flood():
    while True:
        tx.send(can.Message(arbitration_id=1, data=b"x"))
threading.Thread(target=flood, daemon=True).start()
assert rx.recv(20) is not None
print("EXITING", flush=True)
"""
    done = subprocess.run(
        [python, "-c", code], capture_output=True, text=True, timeout=30, env=child_env()
    )
    assert done.returncode == 0, done.stderr
    assert "EXITING" in done.stdout


# ---------------------------------------------------------------------------------------------
# in one process (each ZenohBus is its own zenoh session, so they meet over loopback TCP)


def test_receive_own_messages_off_and_on(open_bus_here: Callable[..., ZenohBus]) -> None:
    quiet = open_bus_here()
    echo = open_bus_here(receive_own_messages="true")
    other = open_bus_here()
    assert quiet.wait_for_peers(2, 20) and echo.wait_for_peers(2, 20)
    assert other.wait_for_peers(2, 20)

    quiet.send(can.Message(arbitration_id=0x11, is_extended_id=False))
    echo.send(can.Message(arbitration_id=0x22, is_extended_id=False))
    # `other` answers each after it has seen both, so whatever reached `quiet` / `echo` before
    # the answer is everything they will ever get of those two frames.
    seen = sorted(other.recv(20).arbitration_id for _ in range(2))  # type: ignore[union-attr]
    assert seen == [0x11, 0x22]
    other.send(can.Message(arbitration_id=0x33, is_extended_id=False))

    quiet_got = [quiet.recv(20) for _ in range(2)]
    assert [m.arbitration_id for m in quiet_got if m] == [0x22, 0x33]  # never its own 0x11
    echo_got = {m.arbitration_id: m for m in (echo.recv(20) for _ in range(2)) if m}
    assert sorted(echo_got) == [0x11, 0x22]  # its own 0x22 came back, in either order
    last = echo.recv(20)
    assert last is not None and last.arbitration_id == 0x33
    own = echo_got[0x22]
    assert own.is_rx is False and own.channel == "t" and echo_got[0x11].is_rx
    assert all(m is not None and m.is_rx for m in quiet_got)


def test_batches_hold_and_flush_keep_the_order(open_bus_here: Callable[..., ZenohBus]) -> None:
    tx = open_bus_here(receive_own_messages=True)
    rx = open_bus_here()
    assert tx.wait_for_peers(1, 20) and rx.wait_for_peers(1, 20)
    frames = [can.Message(arbitration_id=i, data=bytes([i]), is_extended_id=False) for i in (1, 2)]
    tx.send_batch(frames)
    own = [tx.recv(20) for _ in range(2)]
    tx.hold()
    tx.send(can.Message(arbitration_id=3, is_extended_id=False))
    tx.send_batch([can.Message(arbitration_id=4, is_extended_id=False)])
    assert not tx.pending()  # held: nothing went out, nothing echoed yet
    tx.flush()
    assert tx.pending()
    tx.send(can.Message(arbitration_id=5, is_extended_id=False))  # the hold ended
    got = [rx.recv(20) for _ in range(5)]
    assert [m.arbitration_id for m in got if m] == [1, 2, 3, 4, 5]
    assert got[1] is not None and got[1].data == bytes([2]) and got[1].is_rx
    own += [tx.recv(20) for _ in range(3)]
    assert [m.arbitration_id for m in own if m] == [1, 2, 3, 4, 5]
    assert all(m is not None and m.is_rx is False for m in own) and not tx.pending()
    assert rx.recv(0) is None and not rx.pending()


def test_filters_extended_ids_and_timestamps(open_bus_here: Callable[..., ZenohBus]) -> None:
    rx = open_bus_here(
        can_filters=[
            {"can_id": 0x1ABCDEF, "can_mask": 0x1FFFFFFF, "extended": True},
            {"can_id": 0x30, "can_mask": 0x7F0},
        ]
    )
    tx = open_bus_here()
    assert tx.wait_for_peers(1, 20)
    before = time.time()
    for arb_id, ext in [
        (0x100, False),
        (0x1ABCDEF, True),
        (0x0ABCDEF, True),
        (0x3F, False),
        (0x1ABCDEE, True),
    ]:
        tx.send(can.Message(arbitration_id=arb_id, is_extended_id=ext, data=b"\xaa" * 8))
    tx.send(can.Message(arbitration_id=0x31, is_extended_id=False, is_remote_frame=True, dlc=4))
    first, second, third = (rx.recv(20) for _ in range(3))
    after = time.time()
    assert first is not None and second is not None and third is not None
    assert (first.arbitration_id, first.is_extended_id) == (0x1ABCDEF, True)
    assert (second.arbitration_id, second.is_extended_id) == (0x3F, False)
    assert third.is_remote_frame and third.dlc == 4 and third.arbitration_id == 0x31
    for msg in (first, second, third):
        assert before <= msg.timestamp <= after  # the sender's time.time() at send
        assert msg.channel == "t"


def test_clients_reconnect_to_the_successor_of_a_hub_that_left(
    open_bus_here: Callable[..., ZenohBus], endpoint: str
) -> None:
    first = open_bus_here()
    b, c = open_bus_here(), open_bus_here()
    assert first.mode == "router" and first.listen_endpoints == [endpoint]  # the hub
    assert b.mode == c.mode == "client" and b.listen_endpoints == []
    assert b.wait_for_peers(2, 20) and c.wait_for_peers(2, 20)
    b.send(can.Message(arbitration_id=0x1, is_extended_id=False))
    got = c.recv(20)
    assert got is not None and got.arbitration_id == 0x1  # client to client through the hub
    first.shutdown()
    late = open_bus_here()
    assert late.mode == "router" and late.listen_endpoints == [endpoint]  # claims the endpoint
    assert late.wait_for_peers(2, 20), "the clients did not reconnect to the new hub"
    assert b.wait_for_peers(2, 20) and c.wait_for_peers(2, 20)
    late.send(can.Message(arbitration_id=0x2, is_extended_id=False))
    for bus in (b, c):
        msg = bus.recv(20)
        assert msg is not None and msg.arbitration_id == 0x2


def test_client_mode_retries_until_someone_listens(
    open_bus_here: Callable[..., ZenohBus], endpoint: str
) -> None:
    with pytest.raises(BusError, match="could not open") as info:
        ZenohBus("t", mode="client", connect=endpoint, open_timeout_s=0.2)
    assert ".rs:" not in str(info.value) and "\n" not in str(info.value)  # one line, zenoh's why
    opened: list[ZenohBus] = []
    thread = threading.Thread(
        target=lambda: opened.append(open_bus_here(mode="client", open_timeout_s=20))
    )
    thread.start()
    peer = open_bus_here()
    thread.join(30)
    assert opened, "client did not open"
    client = opened[0]
    assert client.listen_endpoints == []
    assert peer.wait_for_peers(1, 20)
    client.send(can.Message(arbitration_id=0x5, is_extended_id=False))
    msg = peer.recv(20)
    assert msg is not None and msg.arbitration_id == 0x5


def test_hub_router_serves_every_bus(
    spawn: Callable[..., Child],
    python: str,
    open_bus_here: Callable[..., ZenohBus],
    endpoint: str,
) -> None:
    hub = spawn([python, "-m", "protocol.zenoh_hub", "--listen", endpoint])
    hub.expect("zenoh hub")
    peer_a = open_bus_here()
    assert peer_a.mode == "client" and peer_a.listen_endpoints == []  # the hub holds it
    peer_b = open_bus_here()
    client = open_bus_here(mode="client")
    for bus in (peer_a, peer_b, client):
        assert bus.wait_for_peers(2, 20)
    for n, bus in enumerate((peer_a, peer_b, client)):
        bus.send(can.Message(arbitration_id=0x50 + n, is_extended_id=False))
    for n, bus in enumerate((peer_a, peer_b, client)):
        got = sorted(m.arbitration_id for m in (bus.recv(20) for _ in range(2)) if m)
        assert got == sorted({0x50, 0x51, 0x52} - {0x50 + n})
    hub.proc.send_signal(signal.SIGINT)
    assert hub.wait() == 0


def test_hub_refuses_a_non_loopback_listener(python: str) -> None:
    done = subprocess.run(
        [python, "-m", "protocol.zenoh_hub", "--listen", "tcp/0.0.0.0:7458"],
        capture_output=True,
        text=True,
        timeout=30,
        env=child_env(),
    )
    assert done.returncode == 2 and "allow_remote" in done.stderr


def test_python_can_factory_and_context_manager(endpoint: str) -> None:
    with can.Bus(
        interface="zenoh",
        channel="cm",
        connect=endpoint,
        allow_remote="false",
        open_timeout_s="1.5",
        bitrate=500000,
    ) as bus:
        assert isinstance(bus, ZenohBus)
        assert "shield_hil/can/cm" in bus.channel_info
    bus.shutdown()  # idempotent
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1))


# ---------------------------------------------------------------------------------------------
# policy and options (no network)


@pytest.mark.parametrize(
    "option, value",
    [
        ("connect", "tcp/10.1.2.3:7458"),
        ("connect", "tcp/127.0.0.1:7458,tls/rig.example.org:7447"),
        ("listen", "tcp/0.0.0.0:7458"),
        ("listen", "tcp/[::]:0"),
    ],
)
def test_non_loopback_endpoint_refused_without_allow_remote(option: str, value: str) -> None:
    with pytest.raises(ConfigError, match=r"not on loopback.*allow_remote=true"):
        ZenohBus("t", **{option: value})


def test_endpoint_policy_helpers() -> None:
    for ep in [
        "tcp/127.0.0.1:7458",
        "tcp/localhost:1",
        "tcp/[::1]:7458",
        "tcp/127.8.0.1:1",
        "unixsock-stream//run/shield-hil/x.sock",
        "tls/localhost:7447?x=1#iface=lo",
    ]:
        assert is_loopback_endpoint(ep), ep
    for ep in ["tcp/0.0.0.0:7458", "tcp/[::]:0", "tcp/192.168.1.2:1", "quic/rig.lab:7447"]:
        assert not is_loopback_endpoint(ep), ep
    check_endpoints(["tcp/192.168.1.2:7447"], "connect", allow_remote=True)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"mode": "router2"}, "mode"),
        ({"allow_remote": "maybe"}, "allow_remote"),
        ({"receive_own_messages": 2}, "receive_own_messages"),
        ({"open_timeout_s": "soon"}, "open_timeout_s"),
        ({"rx_queue_size": 0}, r"rx_queue_size=0: expected an integer 1\.\.10000000"),
        ({"rx_queue_size": 1.5}, r"rx_queue_size=1\.5: expected an integer"),  # not truncated
        ({"rx_queue_size": "many"}, "rx_queue_size='many'"),
        ({"rx_queue_size": "+-5"}, r"rx_queue_size='\+-5': expected an integer"),
        ({"conect": "tcp/127.0.0.1:1"}, "unknown option"),
        ({"mode": "client", "listen": "tcp/127.0.0.1:1"}, "client cannot listen"),
        ({"connect": "127.0.0.1:7458"}, "proto/address"),
    ],
)
def test_bad_options_raise_config_error(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ZenohBus("t", **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{ nonsense", r"syntax error at line:column 1:1: expected"),
        ("{ mode: 3 }", r"invalid type: integer `3`.* \(at line:column 1:9\)"),
        ('{ transport: { unicast: { lowlatency: "yes" } } }', r'string "yes", expected a boolean'),
    ],
)
def test_a_bad_config_file_is_one_line_naming_it_and_where(
    tmp_path: Path, text: str, match: str
) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        ZenohBus("t", config=str(bad))
    line = str(info.value)
    assert line.startswith(f"zenoh bus option config={str(bad)!r}: ")
    assert "\n" not in line and ".rs:" not in line  # not zenoh's excerpt nor its Rust source


class FakeZenohError(Exception):  # stands for zenoh.ZError: only its text counts
    pass


def test_zenoh_error_line_keeps_the_reasons_and_drops_the_rust_locations() -> None:
    chained = FakeZenohError("cannot open at /src/a.rs:12. caused by: refused at /src/b.rs:3.")
    assert zenoh_error_line(chained) == "cannot open caused by: refused"
    serde = FakeZenohError(
        'JSON error: Message { msg: "bad\\nvalue \\"x\\"", location: Some(Location { line: 2,'
        " column: 5 }) } at /src/lib.rs:1484."
    )
    assert zenoh_error_line(serde) == 'bad value "x" (at line:column 2:5)'
    assert zenoh_error_line(FakeZenohError("")) == "FakeZenohError"


def test_config_file_endpoints_are_used_and_policed(tmp_path: Path, endpoint: str) -> None:
    remote = tmp_path / "remote.json5"
    remote.write_text('{ connect: { endpoints: ["tls/192.0.2.1:7447"] } }')
    with pytest.raises(ConfigError, match=r"192\.0\.2\.1"):
        ZenohBus("t", config=str(remote))
    local = tmp_path / "local.json5"
    local.write_text(
        f'{{ listen: {{ endpoints: ["{endpoint}"] }}, connect: {{ endpoints: [] }},'
        " scouting: { multicast: { enabled: true } } }"
    )
    with ZenohBus("t", config=str(local), connect="none") as bus:
        assert bus.listen_endpoints == [endpoint] and bus.connect_endpoints == []
        # the file asked for multicast scouting; the bus forced it off (no socket on 7446)
        me = psutil.Process()
        assert [c for c in me.net_connections(kind="udp") if c.laddr.port == 7446] == []
        port = int(endpoint.rsplit(":", 1)[1])
        assert {
            c.laddr.ip
            for c in me.net_connections(kind="tcp")
            if c.status == psutil.CONN_LISTEN and c.laddr.port == port
        } == {"127.0.0.1"}


def test_bad_channel_name() -> None:
    with pytest.raises(ConfigError, match="channel"):
        ZenohBus("a/b*")


@given(
    arbitration_id=st.integers(0, 0x1FFFFFFF),
    data=st.binary(max_size=64),
    flags=st.lists(st.booleans(), min_size=5, max_size=5),
    stamp=st.floats(0, 4e9),
)
def test_frame_encoding_round_trip(
    arbitration_id: int, data: bytes, flags: list[bool], stamp: float
) -> None:
    extended, remote, error, brs, esi = flags
    is_fd = len(data) > 8 or brs or esi
    msg = can.Message(
        arbitration_id=arbitration_id if extended else arbitration_id & 0x7FF,
        is_extended_id=extended,
        is_remote_frame=remote and not is_fd,
        is_error_frame=error,
        is_fd=is_fd,
        bitrate_switch=brs and is_fd,
        error_state_indicator=esi and is_fd,
        data=data,
        check=False,
    )
    back = decode_frame(encode_frame(msg, stamp), "ch")
    assert back.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)
    assert back.timestamp == stamp and back.channel == "ch" and back.is_rx


@given(
    frames=st.lists(
        st.tuples(st.integers(0, 0x1FFFFFFF), st.binary(max_size=64), st.booleans()),
        min_size=1,
        max_size=20,
    ),
    stamp=st.floats(0, 4e9),
)
def test_batch_encoding_round_trip(frames: list[tuple[int, bytes, bool]], stamp: float) -> None:
    msgs = [
        can.Message(
            arbitration_id=ident if ext else ident & 0x7FF,
            is_extended_id=ext,
            is_fd=len(data) > 8,
            data=data,
            check=False,
        )
        for ident, data, ext in frames
    ]
    payload = encode_frames(msgs, stamp)
    back = decode_frames(payload, "ch")
    assert len(back) == len(msgs)
    for got, sent in zip(back, msgs, strict=True):
        assert got.equals(sent, timestamp_delta=None, check_channel=False, check_direction=False)
        assert got.timestamp == stamp and got.channel == "ch" and got.is_rx
    assert frame_ids(payload) == [(m.arbitration_id, m.is_extended_id) for m in msgs]
    one = encode_frame(msgs[0], stamp)
    assert decode_frames(one, "ch")[0].arbitration_id == msgs[0].arbitration_id
    assert frame_ids(one) == [(msgs[0].arbitration_id, msgs[0].is_extended_id)]


def test_malformed_batch_raises_bus_error() -> None:
    msgs = [can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False) for i in (1, 2)]
    payload = encode_frames(msgs, 0.0)
    for bad in (payload[:-1], payload + b"\x00", payload[:2], b"\x02\x00"):
        with pytest.raises(BusError, match="batch"):
            decode_frames(bad, "ch")
        assert frame_ids(bad) is None
    with pytest.raises(BusError, match="1 to 255"):
        encode_frames([], 0.0)


def test_malformed_payload_raises_bus_error() -> None:
    with pytest.raises(BusError):
        decode_frame(b"\x01\x02", "ch")
    with pytest.raises(BusError, match="version"):
        decode_frame(b"\x09" + bytes(20), "ch")
