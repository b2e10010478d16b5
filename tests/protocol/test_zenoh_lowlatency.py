"""The bus option ``lowlatency``: zenoh's low-latency transport on a session's links (the keys of
``config.LOWLATENCY`` on top of the safety keys), frames delivered whole and in order whichever
side asks for it, the sender binding of a private mesh unchanged."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from protocol import codec
from protocol.bus import make_run_mesh
from protocol.errors import ConfigError
from protocol.interfaces.zenoh.bus import ZenohBus
from protocol.interfaces.zenoh.config import LOWLATENCY, build_config

from .conftest import Child

DB = codec.load()
THRUST, FEEDBACK = DB.frame_id("ThrustCmd"), DB.frame_id("RigFeedback")

#: liveness only: a frame that has not come in this long is lost (never a timing assertion)
RECV_S = 5.0


def _transport(lowlatency: bool, config_path: str | None = None) -> dict[str, object]:
    cfg = build_config(
        mode="router",
        listen=["tcp/127.0.0.1:0"],
        connect=[],
        config_path=config_path,
        lowlatency=lowlatency,
    )
    unicast = json.loads(cfg.get_json("transport/unicast"))
    return {"lowlatency": unicast["lowlatency"], "qos": unicast["qos"]["enabled"]}


def test_the_option_sets_the_transport_keys_and_keeps_the_safety_ones(tmp_path: Path) -> None:
    assert LOWLATENCY == {
        "transport/unicast/lowlatency": True,
        "transport/unicast/qos/enabled": False,
    }
    assert _transport(True) == {"lowlatency": True, "qos": False}
    assert _transport(False) == {"lowlatency": False, "qos": True}  # zenoh's default
    own = tmp_path / "own.json5"
    own.write_text("{ transport: { unicast: { lowlatency: true, qos: { enabled: false } } } }")
    assert _transport(False, str(own)) == {"lowlatency": True, "qos": False}  # the file's, kept
    cfg = build_config(mode="router", listen=[], connect=[], config_path=None, lowlatency=True)
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False


def test_a_bad_value_is_one_line_naming_the_option() -> None:
    with pytest.raises(ConfigError, match=r"lowlatency='sometimes': expected true or false"):
        ZenohBus("t", lowlatency="sometimes")


def _frames(count: int, base: int) -> list[can.Message]:
    return [
        can.Message(arbitration_id=base, data=struct.pack("<I", i), is_extended_id=False)
        for i in range(count)
    ]


def _received(bus: ZenohBus, count: int) -> list[tuple[int, bytes]]:
    out: list[tuple[int, bytes]] = []
    for _ in range(count):
        msg = bus.recv(RECV_S)
        assert msg is not None, f"frame {len(out)} of {count} never came"
        out.append((msg.arbitration_id, bytes(msg.data)))
    return out


@pytest.fixture
def pair(endpoint: str, request: pytest.FixtureRequest) -> Iterator[tuple[ZenohBus, ZenohBus]]:
    hub_ll, client_ll = request.param
    hub = ZenohBus("t", connect=endpoint, listen="auto", lowlatency=hub_ll)
    client = ZenohBus("t", connect=endpoint, lowlatency=client_ll)
    try:
        assert hub.mode == "router" and client.mode == "client"
        assert client.wait_for_peers(1, RECV_S) and hub.wait_for_peers(1, RECV_S)
        yield hub, client
    finally:
        client.shutdown()
        hub.shutdown()


@pytest.mark.parametrize(
    "pair", [(True, True), (True, False), (False, True)], indirect=True, ids=str
)
def test_frames_arrive_whole_and_in_order_whichever_side_asks(
    pair: tuple[ZenohBus, ZenohBus],
) -> None:
    hub, client = pair
    sent = _frames(300, 0x120)
    for msg in sent[:100]:
        client.send(msg)
    client.send_batch(sent[100:])  # one sample of 200 frames
    assert _received(hub, 300) == [(m.arbitration_id, bytes(m.data)) for m in sent]
    back = _frames(50, 0x130)
    for msg in back:
        hub.send(msg)
    assert _received(client, 50) == [(m.arbitration_id, bytes(m.data)) for m in back]


#: An external controller of a run's mesh in its own process, on the low-latency transport: it
#: sends a frame on the rig's id (not its own), then its own ThrustCmd, and waits for a line.
NODE = r"""
import sys, can
from protocol.interfaces.zenoh.bus import ZenohBus
bus = ZenohBus(sys.argv[1], node="controller", lowlatency=True)
print("READY", bus.user, flush=True)
sys.stdin.readline()
bus.send(can.Message(arbitration_id=int(sys.argv[2]), data=b"\x01", is_extended_id=False))
bus.send(can.Message(arbitration_id=int(sys.argv[3]), data=b"\x02", is_extended_id=False))
print("DONE", flush=True)
sys.stdin.readline()
bus.shutdown()
"""


def test_a_private_mesh_still_binds_each_id_to_its_sender(
    channel: str, spawn: Callable[..., Child], python: str
) -> None:
    """On a run's mesh with the low-latency transport on both sides, a frame on an id another
    node owns is refused and counted, as on the default transport (docs/zenoh-bus.md "Sender
    binding"); the node's own frame comes in."""
    made = make_run_mesh(
        f"zenoh:{channel}", roster=("bench", "rig", "controller"), started=("rig",)
    )
    assert made is not None
    hub = ZenohBus(channel, lowlatency=True)  # this process holds the run's mesh: the hub
    try:
        node = spawn([python, "-c", NODE, channel, str(FEEDBACK), str(THRUST)])
        assert node.expect("READY").split()[1] == "controller"
        assert hub.wait_for_peers(1, RECV_S)
        node.write("go")
        node.expect("DONE")
        assert _received(hub, 1) == [(THRUST, b"\x02")]  # the rig's id never came in
        assert hub.foreign_frames() == {"RigFeedback": 1}
        node.write("exit")
    finally:
        hub.shutdown()
        made.close()
