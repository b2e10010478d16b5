"""One private, authenticated zenoh mesh per channel: where it is, and who may join it.

A *mesh* is a zenoh router (the *hub*) on an ephemeral loopback port, with user/password
authentication and credentials made when the mesh is made. Everything a process of the same OS
user needs to join the channel is a *descriptor*, one JSON file (mode 0600) in the per-user
runtime directory (:func:`runtime_dir`, mode 0700), removed when the hub closes:

``{"channel", "endpoint", "hub_pid", "user", "password", "roles", "owners"}``

- ``user``/``password``: the *tool* credential (``python -m can.logger -i zenoh -c NAME``,
  ``cantools monitor``, ``can.player``). A tool publishes only under its own key, so on a bench
  mesh its frames on an owned id are recognised as foreign (``binding.py``).
- ``roles``: credentials of roster nodes the bench did *not* start itself (``--rig external``).
- ``owners``: ``{frame id: [node, message]}`` on a bench mesh; absent on an ad-hoc mesh.

A bench run makes its mesh with :class:`RunMesh` before it starts its nodes: the bench's own bus
is the hub, and each node it starts gets its credential through an inherited pipe (never argv,
never the environment, never a file), read once by the node's bus (:func:`node_secret`).
Without a bench, the first bus to open a channel makes an ad-hoc mesh (tool credential only).
A run takes a channel over from an ad-hoc mesh (a listener started first); only another run's
mesh refuses it. Every bus that joined (or made) a mesh from the descriptor follows the channel
(:class:`Follower`): when a run takes the channel, or its hub goes, the bus moves to the mesh the
descriptor names then (making an ad-hoc one again when there is none), so a logger started before
a run hears it, and the next run too.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import json
import logging
import os
import secrets
import socket
import stat
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from protocol.errors import BusError, ConfigError
from protocol.interfaces.zenoh.wire import KEY_PREFIX

LOG = logging.getLogger(__name__)

#: environment variable naming the inherited pipe fd that carries a node's credential
SECRET_FD_ENV: Final = "SHIELD_HIL_ZENOH_SECRET_FD"
TOOL_USER: Final = "tool"
HUB_USER: Final = "bench"
#: the users of every bench mesh besides its roster's nodes
USERS: Final = frozenset({HUB_USER, TOOL_USER})
#: how often a bus on a descriptor's mesh checks that the channel still names that mesh
FOLLOW_PERIOD_S: Final = 0.1


@dataclass(frozen=True)
class Credential:
    user: str
    password: str


@dataclass(frozen=True)
class Mesh:
    """A channel's mesh as its descriptor says (``owners`` is None on an ad-hoc mesh)."""

    channel: str
    endpoint: str
    hub_pid: int
    tool: Credential
    roles: Mapping[str, Credential] = field(default_factory=dict)
    owners: Mapping[int, tuple[str, str]] | None = None

    @property
    def of_run(self) -> bool:
        """A bench run's mesh (it has a roster and owners); else an ad-hoc one."""
        return self.owners is not None

    def same_hub(self, other: Mesh | None) -> bool:
        return other is not None and (other.endpoint, other.hub_pid) == (
            self.endpoint,
            self.hub_pid,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "channel": self.channel,
            "endpoint": self.endpoint,
            "hub_pid": self.hub_pid,
            "user": self.tool.user,
            "password": self.tool.password,
            "roles": {k: [c.user, c.password] for k, c in self.roles.items()},
            "owners": None
            if self.owners is None
            else {str(k): list(v) for k, v in self.owners.items()},
        }

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> Mesh:
        owners = doc.get("owners")
        return cls(
            channel=str(doc["channel"]),
            endpoint=str(doc["endpoint"]),
            hub_pid=int(doc["hub_pid"]),
            tool=Credential(str(doc["user"]), str(doc["password"])),
            roles={k: Credential(str(u), str(p)) for k, (u, p) in doc.get("roles", {}).items()},
            owners=None
            if owners is None
            else {int(k): (str(n), str(m)) for k, (n, m) in owners.items()},
        )


@dataclass(frozen=True)
class Hub:
    """What the hub of a mesh needs: every user's password, and the access control."""

    mesh: Mesh
    users: Mapping[str, str]
    access_control: Mapping[str, Any] | None


@dataclass(frozen=True)
class NodeSecret:
    """A node's way into its bench's mesh (never written to disk)."""

    channel: str
    endpoint: str
    credential: Credential
    owners: Mapping[int, tuple[str, str]] | None


_HUBS: dict[str, Hub] = {}  # channel -> the hub this process holds
_FALLBACK: Path | None = None  # the private runtime directory of this process, once made
_NODE_SECRETS: dict[str, NodeSecret] = {}
_fd_read = False


def runtime_dir() -> Path:
    """The per-user runtime directory: the first of these that is private (a directory of this
    user, not a link, mode 0700, under directories no other user can rename it out of):

    1. ``$XDG_RUNTIME_DIR/shield_hil``, when that variable names such a directory;
    2. ``$XDG_CACHE_HOME/shield_hil/run`` (default ``~/.cache/shield_hil/run``, when the home
       exists);
    3. ``<tmp>/shield_hil-<uid>``;
    4. else (another user made those first, or there is no home): a fresh private directory of
       this process (:func:`tempfile.mkdtemp`), with one warning line. The run works; only tools
       of this user in other processes do not find its mesh.

    Each is created (mode 0700) if missing.
    """
    global _FALLBACK
    if _FALLBACK is not None:
        return _FALLBACK
    refused: list[str] = []
    for path in _candidates():
        why = _make_private(path)
        if why is None:
            return path
        refused.append(why)
    _FALLBACK = Path(tempfile.mkdtemp(prefix=f"shield_hil-{os.getuid()}-"))
    atexit.register(_remove_fallback, _FALLBACK)
    LOG.warning(
        "zenoh runtime directory: %s; using %s for this process (other processes of this "
        "user will not find its mesh)",
        "; ".join(refused),
        _FALLBACK,
    )
    return _FALLBACK


def _candidates() -> list[Path]:
    out: list[Path] = []
    base = os.environ.get("XDG_RUNTIME_DIR", "")
    if os.path.isabs(base) and _private_dir(Path(base)):
        out.append(Path(base) / "shield_hil")
    cache = os.environ.get("XDG_CACHE_HOME", "")
    if not os.path.isabs(cache):
        home = os.path.expanduser("~")
        cache = os.path.join(home, ".cache") if os.path.isabs(home) and os.path.isdir(home) else ""
    if cache:
        out.append(Path(cache) / "shield_hil" / "run")
    out.append(Path(tempfile.gettempdir()) / f"shield_hil-{os.getuid()}")
    return out


def _private_dir(path: Path) -> bool:
    """``path`` is a directory (not a link) of this user with mode 0700."""
    try:
        info = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid() and not info.st_mode & 0o077


def _make_private(path: Path) -> str | None:
    """Make ``path`` (0700) if missing; None if it is private, else why it is not (one
    phrase)."""
    uid = os.getuid()
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        with contextlib.suppress(FileExistsError):
            path.mkdir(mode=0o700)
        info = os.lstat(path)
    except OSError as exc:
        return f"cannot make {path} ({exc.strerror or exc})"
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != uid or info.st_mode & 0o077:
        kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a directory"
        return (
            f"{path} is {kind} of uid {info.st_uid} with mode "
            f"{stat.S_IMODE(info.st_mode):o} (needs uid {uid}, mode 700)"
        )
    real = Path(os.path.realpath(path.parent))
    for parent in (real, *real.parents):
        try:
            pinfo = os.stat(parent)
        except OSError as exc:
            return f"cannot check {parent} ({exc.strerror or exc})"
        shared = pinfo.st_mode & 0o022 and not pinfo.st_mode & stat.S_ISVTX
        if pinfo.st_uid not in (0, uid) or shared:
            return f"{path} lies in {parent}, which uid {pinfo.st_uid} or others may change"
    return None


def _remove_fallback(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.rmdir()  # only when empty: a live descriptor is never removed here


def descriptor_path(channel: str) -> Path:
    return runtime_dir() / f"zenoh-{channel}.json"


@contextlib.contextmanager
def channel_lock(channel: str) -> Iterator[None]:
    """Serialise looking up / making a mesh among this user's processes (a lock on the runtime
    directory itself: no lock files left behind; held for milliseconds)."""
    del channel  # one lock for every channel of the user
    fd = os.open(runtime_dir(), os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def live_channels() -> list[str]:
    """Channels of this user that have a live mesh."""
    names = sorted(
        p.name[len("zenoh-") : -len(".json")] for p in runtime_dir().glob("zenoh-*.json")
    )
    return [name for name in names if _safe_load(name) is not None]


def _safe_load(channel: str) -> Mesh | None:
    try:
        return load(channel)
    except BusError:
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def load(channel: str) -> Mesh | None:
    """The live mesh of ``channel``, or None (a descriptor whose hub died is removed)."""
    path = descriptor_path(channel)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise BusError(f"mesh descriptor {path}: {exc}") from exc
    with os.fdopen(fd) as handle:
        info = os.fstat(handle.fileno())
        if info.st_uid != os.getuid() or info.st_mode & 0o077:
            raise BusError(f"mesh descriptor {path}: must belong to uid {os.getuid()}, mode 0600")
        try:
            mesh = Mesh.from_json(json.load(handle))
        except (ValueError, KeyError, TypeError) as exc:
            raise BusError(f"mesh descriptor {path} is malformed: {exc}") from exc
    if not _alive(mesh.hub_pid):
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        return None
    return mesh


def publish(mesh: Mesh) -> None:
    """Write the descriptor (0600). A run's mesh replaces an ad-hoc one (its buses follow,
    :class:`Follower`); any other live mesh of the channel refuses it."""
    current = load(mesh.channel)
    if current is not None and (current.of_run or not mesh.of_run):
        what = "a run" if current.of_run else "a bus"
        raise ConfigError(
            f"zenoh channel {mesh.channel!r} is already in use by {what} of this user "
            f"(pid {current.hub_pid}, {descriptor_path(mesh.channel)}); pick another channel"
        )
    if current is not None:
        LOG.info(
            "zenoh channel %r: the run takes over the ad-hoc mesh of pid %d; its buses follow",
            mesh.channel,
            current.hub_pid,
        )
    path = descriptor_path(mesh.channel)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".zenoh-")  # mode 0600
    with os.fdopen(fd, "w") as handle:
        json.dump(mesh.to_json(), handle)
    os.replace(tmp, path)


def withdraw(mesh: Mesh) -> None:
    """Remove the descriptor if it still describes ``mesh``."""
    with contextlib.suppress(BusError):
        current = load(mesh.channel)
        if (
            current is not None
            and current.endpoint == mesh.endpoint
            and current.hub_pid == mesh.hub_pid
        ):
            descriptor_path(mesh.channel).unlink(missing_ok=True)


class Follower:
    """Follows a channel for a bus on a descriptor's mesh: ``on_move()`` is called (from a
    daemon thread) when the descriptor no longer names ``mesh`` (a run took the channel over,
    the run ended, or the hub died), until :meth:`stop`. ``on_move`` returns the mesh the bus is
    on then, or None when the bus is shut down; if it raises, the next check tries again."""

    def __init__(
        self,
        mesh: Mesh,
        on_move: Callable[[], Mesh | None],
        period_s: float = FOLLOW_PERIOD_S,
    ) -> None:
        self.mesh = mesh
        self._on_move = on_move
        self._period_s = period_s
        self._stop = threading.Event()
        self._seen = self._stamp()
        self._thread = threading.Thread(
            target=self._run, name=f"zenoh-follow-{mesh.channel}", daemon=True
        )
        self._thread.start()

    def _stamp(self) -> tuple[int, int] | None:
        try:
            info = os.stat(descriptor_path(self.mesh.channel))
        except OSError:
            return None
        return info.st_ino, info.st_mtime_ns

    def moved(self) -> bool:
        """The channel's descriptor names another mesh than this bus's (or none)."""
        stamp = self._stamp()
        if stamp is not None and stamp == self._seen and _alive(self.mesh.hub_pid):
            return False
        with channel_lock(self.mesh.channel):
            current = _safe_load(self.mesh.channel)
        self._seen = self._stamp()
        return not self.mesh.same_hub(current)

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            try:
                if not self.moved():
                    continue
                LOG.info("zenoh channel %r: its mesh changed; following it", self.mesh.channel)
                moved_to = self._on_move()
            except Exception:  # never let the thread die: the next check tries again
                LOG.warning(
                    "zenoh channel %r: could not follow its mesh", self.mesh.channel, exc_info=True
                )
                continue
            if moved_to is None:
                return  # the bus is shut down
            self.mesh = moved_to
            self._seen = self._stamp()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)


def free_loopback_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def new_password() -> str:
    return secrets.token_urlsafe(24)


#: zenoh messages that are not frames: declarations, queries, replies, liveliness
_CONTROL_MESSAGES: Final = (
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)


def access_control(channel: str, users: Sequence[str]) -> dict[str, Any]:
    """The hub's ACL (everything it does not allow is refused):

    - declarations, queries, replies and liveliness: every user, any key;
    - frames *into* the hub: any key, except that the session authenticated as ``u`` may not
      put under another user's ``shield_hil/can/<channel>/<o>``, ``.../<o>/**`` (refused at
      the door: never routed, so never counted by anyone);
    - frames *out of* the hub to the other sessions: only keys ``.../<u>/<one chunk>`` of a
      user ``u``. A key with a wildcard (or any other) channel or role chunk, more chunks, or
      another channel reaches nobody but the hub's own bus, whose sender binding counts it.
    """
    base = f"{KEY_PREFIX}/{channel}"
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "control",
                "messages": list(_CONTROL_MESSAGES),
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": ["**"],
            },
            {
                "id": "frames_in",
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": ["**"],
            },
            {
                "id": "frames_out",
                "messages": ["put"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [f"{base}/{u}/*" for u in users],
            },
        ]
        + [
            {
                "id": f"frames_of_{u}",
                "messages": ["put", "delete"],
                "flows": ["ingress"],
                "permission": "deny",
                "key_exprs": [f"{base}/{u}", f"{base}/{u}/**"],
            }
            for u in users
        ],
        "subjects": [{"id": "anyone", "usernames": list(users)}]
        + [{"id": f"not_{u}", "usernames": [o for o in users if o != u]} for u in users],
        "policies": [
            {
                "id": "everyone",
                "rules": ["control", "frames_in", "frames_out"],
                "subjects": ["anyone"],
            }
        ]
        + [
            {"id": f"only_{u}", "rules": [f"frames_of_{u}"], "subjects": [f"not_{u}"]}
            for u in users
        ],
    }


def hub_for(channel: str) -> Hub | None:
    """The hub this process is to hold for ``channel`` (registered by :class:`RunMesh`)."""
    return _HUBS.get(channel)


def node_secret(channel: str) -> NodeSecret | None:
    """This node's credential for ``channel``, read once from the pipe its bench gave it."""
    global _fd_read
    if not _fd_read and SECRET_FD_ENV in os.environ:
        _fd_read = True
        try:
            fd = int(os.environ.pop(SECRET_FD_ENV))
            with os.fdopen(fd, "r") as pipe:
                doc = json.load(pipe)
            secret = NodeSecret(
                channel=str(doc["channel"]),
                endpoint=str(doc["endpoint"]),
                credential=Credential(str(doc["user"]), str(doc["password"])),
                owners=Mesh.from_json({**doc, "hub_pid": 0, "roles": {}}).owners,
            )
            _NODE_SECRETS[secret.channel] = secret
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise BusError(f"cannot read the mesh credential from {SECRET_FD_ENV}: {exc}") from exc
    return _NODE_SECRETS.get(channel)


class RunMesh:
    """The mesh of one bench run: made before the nodes start, removed at the end.

    :param roster: every node of the run (``bench`` is the hub and always in it).
    :param started: the nodes the bench starts itself; the others (external) get their
        credential in the descriptor.
    :param owners: ``{frame id: (node, message)}`` (``binding.owners_from_dbc``).
    """

    def __init__(
        self,
        channel: str,
        roster: Sequence[str],
        started: Sequence[str],
        owners: Mapping[int, tuple[str, str]],
    ) -> None:
        users = {name: new_password() for name in {HUB_USER, *roster, TOOL_USER}}
        external = {n: Credential(n, users[n]) for n in roster if n not in (*started, HUB_USER)}
        self.mesh = Mesh(
            channel=channel,
            endpoint=free_loopback_endpoint(),
            hub_pid=os.getpid(),
            tool=Credential(TOOL_USER, users[TOOL_USER]),
            roles=external,
            owners=dict(owners),
        )
        self._users = users
        with channel_lock(channel):
            publish(self.mesh)
        _HUBS[channel] = Hub(self.mesh, users, access_control(channel, sorted(users)))

    def child_secret(self, node: str) -> tuple[dict[str, str], int]:
        """``(environment additions, fd to inherit)`` carrying ``node``'s credential.
        Close the fd (:func:`os.close`) once the child has started."""
        read_fd, write_fd = os.pipe()
        doc = {**self.mesh.to_json(), "user": node, "password": self._users[node]}
        doc.pop("roles")
        with os.fdopen(write_fd, "w") as pipe:
            json.dump(doc, pipe)  # far below the pipe's buffer: never blocks
        os.set_inheritable(read_fd, True)
        return {SECRET_FD_ENV: str(read_fd)}, read_fd

    def close(self) -> None:
        _HUBS.pop(self.mesh.channel, None)
        withdraw(self.mesh)
