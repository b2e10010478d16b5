"""Who may reach a zenoh channel: the private mesh, authentication, sender binding, floods, TLS.

Real zenoh sessions in real OS processes; a second OS user made for the test.

Length: one test per threat, sharing the mesh and the throw-away user's fixtures.
"""

from __future__ import annotations

import json
import os
import pwd
import shutil
import subprocess
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import psutil
import pytest
import zenoh

from protocol import codec
from protocol.bus import bus_report, make_run_mesh
from protocol.errors import BusError, ConfigError
from protocol.interfaces.zenoh import mesh as mesh_mod
from protocol.interfaces.zenoh.bus import ZenohBus
from protocol.interfaces.zenoh.config import Auth, build_config
from protocol.interfaces.zenoh.mesh import RunMesh
from protocol.interfaces.zenoh.wire import encode_frame, sender_of

from .conftest import Child, child_env, free_loopback_port

DB = codec.load()
THRUST, SYNC = DB.frame_id("ThrustCmd"), DB.frame_id("BenchSync")
UNKNOWN, MARKER = 0x7FF, 0x7F0

#: One zenoh party in its own process. argv[1] is JSON: {channel, node?, frames: [[id, hex]],
#: mark?, repeat?, forge_key?, batch?}. It opens ZenohBus(channel[, node]), prints READY <zid>,
#: waits for a line, sends frames then one MARKER frame, prints DONE and waits for EXIT.
#: forge_key: also put a ThrustCmd payload straight onto that key with the bus's session.
#: batch: send the frames as one batch (``send_batch``), not one by one.
PARTY = r"""
import json, sys, can
from protocol.interfaces.zenoh.wire import encode_frame, sender_of
cfg = json.loads(sys.argv[1])
kw = {"node": cfg["node"]} if cfg.get("node") else {}
bus = can.Bus(interface="zenoh", channel=cfg["channel"], **kw)
print("READY", bus.user, bus.zid, flush=True)
sys.stdin.readline()
import time
t0 = time.perf_counter()
frames = [
    can.Message(arbitration_id=arb_id, data=bytes.fromhex(data), is_extended_id=False)
    for arb_id, data in cfg["frames"] * cfg.get("repeat", 1)
]
if cfg.get("batch"):
    bus.send_batch(frames)
for msg in [] if cfg.get("batch") else frames:
    bus.send(msg)
if cfg.get("forge_key"):
    msg = can.Message(arbitration_id=0x20, data=bytes(8), is_extended_id=False)
    bus._session.put(cfg["forge_key"], encode_frame(msg, 0.0))
bus.send(can.Message(arbitration_id=0x7F0, data=bytes([cfg.get("mark", 0)]), is_extended_id=False))
print("DONE", round(time.perf_counter() - t0, 3), flush=True)
sys.stdin.readline()
bus.shutdown()
"""


@pytest.fixture
def run_mesh(channel: str) -> Iterator[RunMesh]:
    """A bench-style mesh; the rig is 'started' by the test, the controller is external."""
    made = make_run_mesh(
        f"zenoh:{channel}", roster=("bench", "rig", "controller"), started=("rig",)
    )
    assert made is not None
    yield made
    made.close()


@pytest.fixture
def hub(run_mesh: RunMesh, channel: str) -> Iterator[ZenohBus]:
    bus = ZenohBus(channel)  # this process holds the run's mesh: its bus is the hub
    yield bus
    bus.shutdown()


def _party(spawn: Callable[..., Child], python: str, **cfg: object) -> Child:
    child = spawn([python, "-c", PARTY, json.dumps(cfg)])
    child.expect("READY")
    return child


def _until_markers(bus: ZenohBus, count: int) -> list[can.Message]:
    """Frames received until ``count`` MARKER frames came (each sender's frames before it)."""
    got: list[can.Message] = []
    while sum(m.arbitration_id == MARKER for m in got) < count:
        msg = bus.recv(30.0)
        assert msg is not None, f"only {got} arrived"
        got.append(msg)
    return got


def _listeners(pids: set[int]) -> set[tuple[str, int]]:
    return {
        (c.laddr.ip, c.laddr.port)
        for c in psutil.net_connections(kind="inet")
        if c.status == psutil.CONN_LISTEN and c.pid in pids
    }


def test_a_run_mesh_is_private_ephemeral_loopback_and_removed_at_the_end(
    channel: str,
) -> None:
    made = make_run_mesh(
        f"zenoh:{channel}", roster=("bench", "rig", "controller"), started=("rig", "controller")
    )
    assert made is not None
    path = mesh_mod.descriptor_path(channel)
    assert path.stat().st_mode & 0o777 == 0o600
    assert path.parent.stat().st_mode & 0o777 == 0o700
    doc = json.loads(path.read_text())
    port = int(doc["endpoint"].rsplit(":", 1)[1])
    assert doc["endpoint"].startswith("tcp/127.0.0.1:") and port != 7458
    assert doc["user"] == "tool" and len(doc["password"]) >= 24
    assert doc["roles"] == {}  # both nodes are started by the bench: no node secret on disk
    assert doc["owners"][str(THRUST)] == ["controller", "ThrustCmd"]
    assert doc["owners"][str(SYNC)] == ["bench", "BenchSync"]
    with pytest.raises(ConfigError, match="already in use"):
        make_run_mesh(f"zenoh:{channel}", roster=("bench",), started=())
    bus = ZenohBus(channel)
    try:
        assert bus.mode == "router" and bus.listen_endpoints == [doc["endpoint"]]
        listening = _listeners({os.getpid()})
        assert (("127.0.0.1", port)) in listening
        assert {ip for ip, _ in listening} == {"127.0.0.1"}
        assert all(p != 7458 for _, p in listening)
    finally:
        bus.shutdown()
        made.close()
    assert not path.exists()
    assert make_run_mesh("zenoh:x?connect=tcp/127.0.0.1:1", roster=("bench",), started=()) is None


def test_a_stale_descriptor_of_a_dead_hub_is_replaced(channel: str) -> None:
    pid = 2**22 + 17  # beyond pid_max on this kernel: no such process
    stale = mesh_mod.Mesh(channel, "tcp/127.0.0.1:1", pid, mesh_mod.Credential("tool", "x"))
    mesh_mod.publish(stale)
    with ZenohBus(channel) as bus:  # makes a fresh ad-hoc mesh in place of the dead one
        assert bus.mode == "router" and bus.listen_endpoints != ["tcp/127.0.0.1:1"]
        assert mesh_mod.load(channel).hub_pid == os.getpid()  # type: ignore[union-attr]
    assert mesh_mod.load(channel) is None


@pytest.mark.parametrize("tool_batch", [False, True], ids=["frames", "batch"])
def test_sender_binding_drops_and_names_foreign_frames_and_acl_stops_forged_keys(
    hub: ZenohBus,
    channel: str,
    spawn: Callable[..., Child],
    python: str,
    tool_batch: bool,
) -> None:
    """With ``batch`` the tool's foreign frames share one sample with a frame it may send: the
    hub drops them one by one and keeps that frame."""
    cmd = bytes(8).hex()
    controller = _party(
        spawn,
        python,
        channel=channel,
        node="controller",
        mark=1,
        frames=[[THRUST, cmd]] * 3 + [[UNKNOWN, "01"]],
    )
    tool = _party(
        spawn,
        python,
        channel=channel,
        mark=2,
        frames=[[THRUST, cmd]] * 5 + [[SYNC, cmd]] * 2 + [[UNKNOWN, "02"]],
        batch=tool_batch,
    )
    forger = _party(
        spawn,
        python,
        channel=channel,
        mark=3,
        frames=[],
        forge_key=f"shield_hil/can/{channel}/controller/forged",
    )
    listener = _party(spawn, python, channel=channel, mark=4, frames=[])
    users = {c: c.seen[-1].split()[1:] for c in (controller, tool, forger, listener)}
    assert users[controller][0] == "controller" and users[tool][0] == "tool"
    for child in (controller, tool, forger, listener):
        child.write("GO")
        child.expect("DONE")
    got = _until_markers(hub, 4)
    thrust = [m for m in got if m.arbitration_id == THRUST]
    assert len(thrust) == 3  # the controller's; the tool's dropped; the forged key refused
    assert sorted(m.data[0] for m in got if m.arbitration_id == UNKNOWN) == [1, 2]
    assert not any(m.arbitration_id == SYNC for m in got)
    assert hub.foreign_frames() == {"ThrustCmd": 5, "BenchSync": 2}
    tool_session = f"tool/{users[tool][1]}"
    assert hub.foreign_sources() == {"ThrustCmd": [tool_session], "BenchSync": [tool_session]}
    report = bus_report(hub)
    assert report["foreign_frames"] == {"ThrustCmd": 5, "BenchSync": 2}
    assert report["shed_frames"] == 0
    for child in (controller, tool, forger, listener):
        child.write("EXIT")
        assert child.wait() == 0


@pytest.mark.parametrize(
    ("key", "sender"),
    [
        ("shield_hil/can/ch/rig/0a1b", ("rig", "0a1b")),
        ("shield_hil/can/ch/*/0a1b", None),
        ("shield_hil/can/c$*/rig/0a1b", None),
        ("shield_hil/can/ch/r$*/0a1b", None),
        ("shield_hil/can/ch/rig/*", None),
        ("shield_hil/can/ch/rig/$*1b", None),
        ("shield_hil/can/ch/**", None),
        ("shield_hil/can/ch/rig/0a1b/x", None),
        ("shield_hil/can/ch/rig", None),
        ("shield_hil/can/chx/rig/0a1b", None),
        ("shield_hil/can/ch/rig/0a1b\n", None),
    ],
)
def test_only_a_literal_sender_key_of_the_channel_names_a_sender(
    key: str, sender: tuple[str, str] | None
) -> None:
    assert sender_of(key, "ch") == sender


#: A node the bench started (its credential from the pipe): prints READY <user> <zid>, receives
#: until a MARKER frame comes, prints GOT {ids, foreign, sources} and waits for a line.
NODE = r"""
import json, sys, can
bus = can.Bus(interface="zenoh", channel=sys.argv[1])
print("READY", bus.user, bus.zid, flush=True)
ids = []
while not ids or ids[-1] != 0x7F0:
    msg = bus.recv(60.0)
    assert msg is not None, ids
    ids.append(msg.arbitration_id)
doc = {"ids": ids, "foreign": bus.foreign_frames(), "sources": bus.foreign_sources()}
print("GOT", json.dumps(doc), flush=True)
sys.stdin.readline()
bus.shutdown()
"""

#: Every message a roster node owns, and its owner.
OWNED = {"ThrustCmd": "controller", "BenchSync": "bench", "RigFeedback": "rig"}


def _forged_keys(channel: str, owner: str, zid: str) -> dict[str, str]:
    """The keys a session holding the tool credential (session ``zid``) tries, to pass for
    ``owner``: every form a subscriber of the channel would match, and two it would not."""
    base = f"shield_hil/can/{channel}"
    return {
        "role *": f"{base}/*/{zid}",
        "channel $*": f"shield_hil/can/{channel[:-2]}$*/{owner}/{zid}",
        "role $*": f"{base}/{owner[:-2]}$*/{zid}",
        "channel **": f"{base}/**",
        "prefix **": "shield_hil/can/**",
        "all **": "**",
        "own role, zid *": f"{base}/tool/*",
        "own role, extra chunk": f"{base}/tool/{zid}/{owner}",
        "own role, not its zid": f"{base}/tool/{'0' * 31}1",  # source_info says who it is
        "own key": f"{base}/tool/{zid}",
        "no role": f"{base}/{zid}",
        # never delivered to anyone: refused by the hub's access control, or another channel
        "another role": f"{base}/{owner}/{zid}",
        "another channel": f"shield_hil/can/{channel}x/{owner}/{zid}",
    }


#: forms that reach no session but the hub (its access control passes on only plain role keys)
HUB_ONLY = {"role *", "channel $*", "role $*", "channel **", "prefix **", "all **"}
HUB_ONLY |= {"own role, extra chunk", "no role"}
#: forms the hub passes on: the role chunk is the tool's own, every node drops them itself
PASSED_ON = {"own role, zid *", "own role, not its zid", "own key"}


def test_a_session_sends_only_on_its_own_literal_key(
    run_mesh: RunMesh,
    hub: ZenohBus,
    channel: str,
    spawn: Callable[..., Child],
    python: str,
) -> None:
    """A raw zenoh session with the tool credential forges every owned message under every key
    form: nothing reaches the hub's or a node's receive queue; each frame is counted and named
    by the key it came on (or the tool's session) by everyone who saw it."""
    env, fd = run_mesh.child_secret("rig")
    try:
        rig = spawn([python, "-c", NODE, channel], env=env, pass_fds=(fd,))
        assert rig.expect("READY").split()[1] == "rig"
    finally:
        os.close(fd)
    found = mesh_mod.load(channel)
    assert found is not None
    cfg = build_config(
        mode="client",
        listen=[],
        connect=[found.endpoint],
        config_path=None,
        auth=Auth(found.tool.user, found.tool.password),
    )
    keys: dict[tuple[str, str], str] = {}
    with zenoh.open(cfg) as tool:
        zid = str(tool.zid())
        me = tool.declare_publisher(f"shield_hil/can/{channel}/tool/{zid}")
        for message, owner in OWNED.items():
            frame = can.Message(arbitration_id=DB.frame_id(message), is_extended_id=False)
            payload = encode_frame(frame, 0.0)
            for form, key in _forged_keys(channel, owner, zid).items():
                keys[message, form] = key
                info = zenoh.SourceInfo(me.id, 1) if form == "own role, not its zid" else None
                tool.put(key, payload, source_info=info)
        me.put(encode_frame(can.Message(arbitration_id=MARKER, is_extended_id=False), 0.0))
        got = _until_markers(hub, 1)
        node = json.loads(rig.expect("GOT").split(" ", 1)[1])
    assert [m.arbitration_id for m in got] == [MARKER]  # nothing forged reached the hub's queue
    assert node["ids"] == [MARKER]  # nor the rig's
    for seen, forms, where in (
        (hub.foreign_frames(), HUB_ONLY | PASSED_ON, hub.foreign_sources()),
        (node["foreign"], PASSED_ON, node["sources"]),
    ):
        assert seen == {message: len(forms) for message in OWNED}, (forms, seen)
        for message in OWNED:
            named = set(where[message])
            for form in forms:
                key = keys[message, form]
                name = {
                    "own key": f"tool/{zid}",
                    "own role, not its zid": f"{key} from {zid}",
                }.get(form, key)
                assert name in named, (message, form, named)
    report = bus_report(hub)
    assert report["foreign_frames"] == hub.foreign_frames()
    rig.write("EXIT")
    assert rig.wait() == 0


def test_a_node_started_by_the_bench_reads_its_credential_from_a_pipe(
    run_mesh: RunMesh,
    hub: ZenohBus,
    channel: str,
    python: str,
) -> None:
    env, fd = run_mesh.child_secret("rig")
    code = (
        f"import can, os; b = can.Bus(interface='zenoh', channel={channel!r}); "
        "print(b.user, 'SHIELD_HIL_ZENOH_SECRET_FD' in os.environ); "
        "b.send(can.Message(arbitration_id=0x30, is_extended_id=False)); b.shutdown()"
    )
    try:
        done = subprocess.run(
            [python, "-c", code],
            capture_output=True,
            text=True,
            timeout=60,
            env={**child_env(), **env},
            pass_fds=(fd,),
        )
    finally:
        os.close(fd)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["rig", "False"]  # authenticated as rig; the fd is consumed
    msg = hub.recv(30.0)
    assert msg is not None and msg.arbitration_id == 0x30
    assert hub.foreign_frames() == {}  # RigFeedback (0x30) is the rig's own


#: Run as a throw-away OS user: the interpreter lives where that user may not enter, so the
#: process starts as root, imports what it needs, then drops to the user for good (setgid,
#: setgroups, setuid) before it touches the mesh.
OTHER_USER = r"""
import json, os, sys, can, zenoh
import protocol.zenoh_bus  # the entry point python-can loads, before the checkout is out of reach
import protocol.interfaces.zenoh.bus, protocol.interfaces.zenoh.mesh as mesh_mod
from protocol.interfaces.zenoh.config import Auth, build_config
cfg = json.loads(sys.argv[1])
os.setgroups([]); os.setgid(cfg["gid"]); os.setuid(cfg["uid"])
assert os.getuid() == cfg["uid"] and os.geteuid() == cfg["uid"]
out = {}
try:
    open(cfg["descriptor"]).read(); out["read"] = "yes"
except PermissionError:
    out["read"] = "denied"
for name, auth in (("none", None), ("guess", Auth("tool", "guess")),
                   ("bench", Auth("bench", "guess"))):
    try:
        zenoh.open(build_config(mode="client", listen=[], connect=[cfg["endpoint"]],
                                config_path=None, auth=auth)).close(); out[name] = "joined"
    except zenoh.ZError:
        out[name] = "refused"
bus = can.Bus(interface="zenoh", channel=cfg["channel"])  # its own user's mesh, not ours
out["own_mesh"] = [bus.mode, bus.listen_endpoints]
bus.send(can.Message(arbitration_id=0x20, data=bytes(8), is_extended_id=False))
bus.shutdown()
print("RESULT", json.dumps(out), flush=True)
"""


@pytest.fixture
def other_user() -> Iterator[pwd.struct_passwd]:
    name = f"shx{uuid.uuid4().hex[:8]}"
    subprocess.run(["useradd", "-M", "-s", "/bin/false", name], check=True, timeout=30)
    try:
        yield pwd.getpwnam(name)
    finally:
        entry = pwd.getpwnam(name)
        shutil.rmtree(
            Path(tempfile.gettempdir()) / f"shield_hil-{entry.pw_uid}", ignore_errors=True
        )
        subprocess.run(["userdel", name], check=True, timeout=30)


def test_another_os_user_cannot_read_the_descriptor_join_or_inject(
    hub: ZenohBus,
    channel: str,
    other_user: pwd.struct_passwd,
    python: str,
    spawn: Callable[..., Child],
) -> None:
    path = mesh_mod.descriptor_path(channel)
    endpoint = json.loads(path.read_text())["endpoint"]
    cat = subprocess.run(
        ["runuser", "-u", other_user.pw_name, "--", "cat", str(path)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert cat.returncode != 0 and "Permission denied" in cat.stderr
    cfg = {
        "uid": other_user.pw_uid,
        "gid": other_user.pw_gid,
        "descriptor": str(path),
        "endpoint": endpoint,
        "channel": channel,
    }
    done = subprocess.run(
        [python, "-c", OTHER_USER, json.dumps(cfg)],
        capture_output=True,
        text=True,
        timeout=120,
        env=child_env(),
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.split("RESULT ", 1)[1])
    assert out["read"] == "denied"
    assert (out["none"], out["guess"], out["bench"]) == ("refused", "refused", "refused")
    mode, listen = out["own_mesh"]
    assert mode == "router" and listen != [endpoint]  # a mesh of its own, in its own directory
    # nothing of the other user reached our hub: the next frame is our own marker
    marker = _party(spawn, python, channel=channel, frames=[], mark=9)
    marker.write("GO")
    marker.expect("DONE")
    first = hub.recv(30.0)
    assert first is not None and first.arbitration_id == MARKER and first.data[0] == 9
    assert hub.foreign_frames() == {}
    marker.write("EXIT")
    assert marker.wait() == 0


#: The victim: opens the channel's mesh twice (hub and client), sends a frame from one to the
#: other, prints RESULT {mode, runtime directory, frame id}.
VICTIM = r"""
import json, os, sys, can
from protocol.interfaces.zenoh import mesh as mesh_mod
with can.Bus(interface="zenoh", channel=sys.argv[1]) as hub, \
        can.Bus(interface="zenoh", channel=sys.argv[1]) as client:
    client.send(can.Message(arbitration_id=0x123, is_extended_id=False))
    msg = hub.recv(30.0)
    used = mesh_mod.runtime_dir()
    out = {"modes": [hub.mode, client.mode], "dir": str(used), "uid": used.stat().st_uid,
           "mode": used.stat().st_mode & 0o777, "id": None if msg is None else msg.arbitration_id}
print("RESULT", json.dumps(out), flush=True)
"""


def _as_user(user: pwd.struct_passwd, *argv: str) -> None:
    subprocess.run(["runuser", "-u", user.pw_name, "--", *argv], check=True, timeout=30)


@pytest.mark.parametrize("home", ["private", "squatted"])
def test_another_user_who_makes_the_runtime_directory_first_never_blocks_a_run(
    other_user: pwd.struct_passwd, channel: str, python: str, home: str
) -> None:
    """Without ``XDG_RUNTIME_DIR``, another user makes the predictable ``<tmp>/shield_hil-<uid>``
    first (a directory of theirs; with a squatted home also a link, and the home's cache
    folder). The victim's buses still meet: in their private home folder, or else in a fresh
    private directory of the process, with one warning line."""
    shared = Path(tempfile.mkdtemp(prefix="shx-tmp-"))  # a second /tmp: root's, sticky, 1777
    try:
        shared.chmod(0o1777)
        predictable = shared / f"shield_hil-{os.getuid()}"
        if home == "private":
            _as_user(other_user, "mkdir", "-m", "700", str(predictable))
            home_dir = shared / "home-of-the-victim"
            home_dir.mkdir(mode=0o700)
        else:
            _as_user(other_user, "mkdir", "-m", "777", str(shared / "theirs"))
            _as_user(other_user, "ln", "-s", str(shared / "theirs"), str(predictable))
            home_dir = shared / "shared-home"  # a home another user owns (HOME=/tmp, say)
            _as_user(other_user, "mkdir", "-m", "777", str(home_dir))
            _as_user(other_user, "mkdir", "-p", "-m", "777", str(home_dir / ".cache/shield_hil"))
        env = {k: v for k, v in child_env().items() if not k.startswith("XDG_")}
        env.update(TMPDIR=str(shared), HOME=str(home_dir))
        done = subprocess.run(
            [python, "-c", VICTIM, channel],
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )
        assert done.returncode == 0, done.stderr
        out = json.loads(done.stdout.split("RESULT ", 1)[1])
        assert out["modes"] == ["router", "client"] and out["id"] == 0x123
        used = Path(out["dir"])
        assert (out["uid"], out["mode"]) == (os.getuid(), 0o700)
        if home == "private":
            assert used == home_dir / ".cache" / "shield_hil" / "run"
            assert done.stderr.strip() == ""
        else:
            assert used.parent == shared and used.name.startswith(f"shield_hil-{os.getuid()}-")
            assert not used.exists()  # removed at exit
            lines = done.stderr.strip().splitlines()
            assert len(lines) == 1 and "zenoh runtime directory" in lines[0], done.stderr
            assert str(predictable) in lines[0] and str(home_dir) in lines[0]
            assert not any((shared / "theirs").iterdir())  # nothing of ours in theirs
    finally:
        shutil.rmtree(shared, ignore_errors=True)


def test_addresses_learned_from_peers_are_never_dialled(channel: str) -> None:
    """A credentialed peer that listens on 127.0.0.2 and gossips: nobody of ours dials it."""
    rogue_port = free_loopback_port()
    with ZenohBus(channel) as hub_bus, ZenohBus(channel) as client:
        tool = mesh_mod.load(channel)
        assert tool is not None
        cfg = zenoh.Config()
        for key, value in (
            ("mode", "peer"),
            ("scouting/multicast/enabled", False),
            ("scouting/gossip/enabled", True),
            ("listen/endpoints", [f"tcp/127.0.0.2:{rogue_port}"]),
            ("connect/endpoints", [tool.endpoint]),
            ("transport/auth/usrpwd", {"user": "tool", "password": tool.tool.password}),
        ):
            cfg.insert_json5(key, json.dumps(value))
        with zenoh.open(cfg) as rogue:
            assert client.wait_for_peers(1, 20)
            rogue.put(
                f"shield_hil/can/{channel}/tool/rogue", bytes([1, 0, 0xF0, 7, 0, 0, 0]) + bytes(9)
            )
            msg = client.recv(30.0)  # the rogue is in the mesh and its gossip has gone round
            assert msg is not None and msg.arbitration_id == MARKER
            remote = {c.raddr.ip for c in psutil.Process().net_connections(kind="inet") if c.raddr}
            assert remote == {"127.0.0.1"}, remote
            assert hub_bus.mode == "router" and client.mode == "client"
    with pytest.raises(ConfigError, match="not on loopback"):
        ZenohBus(channel, connect="vsock/VMADDR_CID_ANY:7447")


def test_two_channels_never_see_each_others_frames(channel: str) -> None:
    other = channel + "_b"
    with (
        ZenohBus(channel) as a1,
        ZenohBus(channel) as a2,
        ZenohBus(other) as b1,
        ZenohBus(other) as b2,
    ):
        assert a1.listen_endpoints != b1.listen_endpoints
        assert a2.wait_for_peers(1, 20) and b2.wait_for_peers(1, 20)
        a2.send(can.Message(arbitration_id=0x1, is_extended_id=False))
        b2.send(can.Message(arbitration_id=0x2, is_extended_id=False))
        a2.send(can.Message(arbitration_id=0x3, is_extended_id=False))
        b2.send(can.Message(arbitration_id=0x4, is_extended_id=False))
        assert [a1.recv(30).arbitration_id for _ in range(2)] == [0x1, 0x3]  # type: ignore
        assert [b1.recv(30).arbitration_id for _ in range(2)] == [0x2, 0x4]  # type: ignore
        assert a1.peers() == {a2.zid} and b1.peers() == {b2.zid}


def test_bad_mesh_options() -> None:
    with pytest.raises(ConfigError, match="rx_queue_size"):
        ZenohBus("t", rx_queue_size=0)
    with pytest.raises(ConfigError, match="mode=client needs connect"):
        ZenohBus("t", mode="client", listen="auto")


def test_a_refused_credential_is_a_bus_error(hub: ZenohBus, channel: str, tmp_path: Path) -> None:
    endpoint = json.loads(mesh_mod.descriptor_path(channel).read_text())["endpoint"]
    cfg = tmp_path / "wrong.json5"
    cfg.write_text(
        json.dumps({"transport": {"auth": {"usrpwd": {"user": "tool", "password": "wrong"}}}})
    )
    with pytest.raises(BusError, match="could not open"):
        ZenohBus(channel, connect=endpoint, mode="client", config=str(cfg), open_timeout_s=0.3)


FLOOD = 20_000


def _drained(bus: ZenohBus, total: int) -> None:
    """Wait until ``total`` frames were queued, shed or dropped as foreign (liveness guard)."""
    deadline = time.monotonic() + 60.0
    while bus._rx.qsize() + bus.shed_frames() + sum(bus.foreign_frames().values()) < total:
        assert time.monotonic() < deadline, "the flood never arrived"
        time.sleep(0.01)


@pytest.mark.parametrize("flooded", ["unknown id", "owned id"])
def test_a_flood_leaves_the_receive_queue_bounded_and_counted(
    hub: ZenohBus,
    channel: str,
    spawn: Callable[..., Child],
    python: str,
    flooded: str,
) -> None:
    frame_id = UNKNOWN if flooded == "unknown id" else THRUST
    size = hub._rx.maxsize
    rss_before = psutil.Process().memory_info().rss
    tool = _party(
        spawn, python, channel=channel, frames=[[frame_id, bytes(8).hex()]], repeat=FLOOD, mark=5
    )
    tool.write("GO")
    elapsed_s = float(tool.expect("DONE").split()[1])
    _drained(hub, FLOOD + 1)  # nobody reads the hub's queue during the flood
    rss_growth_mb = (psutil.Process().memory_info().rss - rss_before) / 1e6
    print(
        f"{flooded}: {FLOOD} frames sent in {elapsed_s:.2f} s; queue {hub._rx.qsize()}/"
        f"{size}, shed {hub.shed_frames()}, foreign {hub.foreign_frames()}, "
        f"RSS +{rss_growth_mb:.1f} MB"
    )
    assert hub._rx.qsize() <= size
    if flooded == "unknown id":  # delivered to listeners, up to the queue's limit
        assert hub._rx.qsize() == size and hub.shed_frames() == FLOOD + 1 - size
        assert hub.foreign_frames() == {}
    else:  # dropped before the queue: it holds only the marker
        assert hub.foreign_frames() == {"ThrustCmd": FLOOD}
        assert hub._rx.qsize() == 1 and hub.shed_frames() == 0
    assert bus_report(hub)["shed_frames"] == hub.shed_frames()
    tool.write("EXIT")
    assert tool.wait() == 0


def _openssl(*args: str, cwd: Path) -> None:
    done = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def _certificates(folder: Path) -> None:
    """A test CA; a hub certificate for 127.0.0.1 and a node certificate, both signed by it;
    and a self-signed rogue (EC P-256 keys: quick to make)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl(
        "req",
        "-x509",
        *ec,
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "1",
        "-subj",
        "/CN=test-ca",
        cwd=folder,
    )
    (folder / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for name in ("hub", "rig"):
        _openssl(
            "req",
            *ec,
            "-keyout",
            f"{name}.key",
            "-out",
            f"{name}.csr",
            "-subj",
            f"/CN={name}",
            cwd=folder,
        )
        _openssl(
            "x509",
            "-req",
            "-in",
            f"{name}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            f"{name}.pem",
            "-days",
            "1",
            "-extfile",
            "san.ext",
            cwd=folder,
        )
    _openssl(
        "req",
        "-x509",
        *ec,
        "-keyout",
        "rogue.key",
        "-out",
        "rogue.pem",
        "-days",
        "1",
        "-subj",
        "/CN=rig",
        cwd=folder,
    )


def test_mutual_tls_between_two_processes_with_a_certificate_made_here(
    tmp_path: Path,
    spawn: Callable[..., Child],
    python: str,
) -> None:
    _certificates(tmp_path)
    endpoint = f"tls/127.0.0.1:{free_loopback_port()}"

    def config(name: str, side: str, cert: str) -> str:
        path = tmp_path / f"{name}.json5"
        tls = {
            "root_ca_certificate": str(tmp_path / "ca.pem"),
            "enable_mtls": True,
            f"{side}_private_key": str(tmp_path / f"{cert}.key"),
            f"{side}_certificate": str(tmp_path / f"{cert}.pem"),
        }
        path.write_text(json.dumps({"transport": {"link": {"tls": tls}}}))
        return str(path)

    hub_proc = spawn(
        [
            python,
            "-m",
            "protocol.zenoh_hub",
            "--listen",
            endpoint,
            "--config",
            config("hub", "listen", "hub"),
        ]
    )
    hub_proc.expect("zenoh hub")
    node_cfg = config("node", "connect", "rig")
    code = (
        "import can, sys; b = can.Bus(interface='zenoh', channel='tls', "
        f"connect={endpoint!r}, config={node_cfg!r}); print('READY', b.mode, flush=True); "
        "b.wait_for_peers(1, 30); "
        "[b.send(can.Message(arbitration_id=0x100 + i, is_extended_id=False)) "
        "for i in range(5)]; sys.stdin.readline(); b.shutdown()"
    )
    with ZenohBus("tls", connect=endpoint, config=config("me", "connect", "rig")) as receiver:
        assert receiver.mode == "client"
        sender = spawn([python, "-c", code])
        assert sender.expect("READY").split() == ["READY", "client"]
        got = [receiver.recv(30.0) for _ in range(5)]
        assert [m.arbitration_id for m in got if m] == [0x100 + i for i in range(5)]
        sender.write("EXIT")
        assert sender.wait() == 0
        with pytest.raises(BusError, match="could not open"):  # not signed by the test CA
            ZenohBus(
                "tls",
                connect=endpoint,
                config=config("rogue", "connect", "rogue"),
                open_timeout_s=0.5,
            )
    with pytest.raises(ConfigError, match="not on loopback"):
        ZenohBus("tls", connect="tls/192.0.2.1:7447", config=config("x", "connect", "rig"))


def test_available_configs_list_the_live_channels_of_this_user(channel: str) -> None:
    with ZenohBus(channel):
        found = [c["channel"] for c in can.detect_available_configs(interfaces=["zenoh"])]
        assert channel in found
    found = [c["channel"] for c in can.detect_available_configs(interfaces=["zenoh"])]
    assert channel not in found
    assert not list(mesh_mod.runtime_dir().glob(f"*{channel}*"))  # nothing left behind
