"""Opening the zenoh session of a bus: which hub, which credential, which mode.

With endpoints given (``connect=``, ``listen=`` or a ``config=`` file that sets them), the
first bus to bind the first loopback ``tcp/`` endpoint is the hub (a router) and the others are
its clients. Otherwise the channel's private mesh (``mesh.py``) decides: the bench's process
holds the hub, a node the bench started joins with its own credential, anyone else with the
tool credential (or an external node's), and without any mesh the bus makes an ad-hoc one.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Mapping
from typing import Any

import zenoh

from protocol.errors import BusError, ConfigError
from protocol.interfaces.zenoh import mesh as mesh_mod
from protocol.interfaces.zenoh.config import (
    Auth,
    build_config,
    check_endpoints,
    endpoints_from_config,
    is_loopback_endpoint,
    load_file,
    parse_endpoints,
    zenoh_error_line,
)


def users_file(users: dict[str, str]) -> int:
    """An anonymous in-memory file (no name on any file system) holding ``user:password``."""
    fd = os.memfd_create("zenoh-users", os.MFD_CLOEXEC)
    os.write(fd, "".join(f"{u}:{p}\n" for u, p in sorted(users.items())).encode())
    return fd


class Opener:
    """Opens one bus's session; afterwards its attributes say how (``mode``, ``user``,
    ``listen``, ``connect``, ``owners`` of a bench mesh, ``made_mesh`` if it made one, ``joined``:
    the descriptor's mesh it is on, which the bus follows; None for the bench's hub, a node the
    bench started and an endpoint given by hand)."""

    def __init__(
        self,
        *,
        channel: str,
        key: str,
        config_path: str | None,
        allow_remote: bool,
        timeout_s: float,
        node: str | None,
        lowlatency: bool = False,
    ) -> None:
        self.channel, self.key, self.config_path = channel, key, config_path
        self.lowlatency = lowlatency
        self.allow_remote, self.timeout_s, self.node = allow_remote, timeout_s, node
        self.user = mesh_mod.TOOL_USER
        self.listen: list[str] = []
        self.connect: list[str] = []
        self.owners: Mapping[int, tuple[str, str]] | None = None
        self.made_mesh: mesh_mod.Mesh | None = None
        self.joined: mesh_mod.Mesh | None = None

    def open(self, connect: object, listen: object, mode: str) -> tuple[zenoh.Session, str]:
        """``(session, "router" | "client")``."""
        explicit = self.explicit_endpoints(connect, listen, mode)
        if explicit is None:
            return self.open_mesh()
        return self.open_explicit(*explicit, mode)

    def explicit_endpoints(
        self, connect: object, listen: object, mode: str
    ) -> tuple[list[str], list[str], bool] | None:
        """(connect, listen, auto listen) when the caller chose endpoints; None: the mesh."""
        file_connect: list[str] = []
        file_listen: list[str] = []
        if self.config_path:
            file_cfg, default_cfg = load_file(self.config_path), zenoh.Config()
            for key, found in (
                ("connect/endpoints", file_connect),
                ("listen/endpoints", file_listen),
            ):
                for m in ("router", "client"):
                    eps = endpoints_from_config(file_cfg, key, m)
                    if eps != endpoints_from_config(default_cfg, key, m):
                        found.extend(ep for ep in eps if ep not in found)
        auto_listen = isinstance(listen, str) and listen.strip().lower() == "auto"
        if connect is None and not file_connect and auto_listen and not file_listen:
            if mode != "auto":
                raise ConfigError(
                    f"zenoh bus: mode={mode} needs connect= (the channel's own "
                    "mesh decides who is the hub)"
                )
            return None
        connect_eps = file_connect if connect is None else parse_endpoints(connect, "connect")
        if auto_listen and file_listen:
            listen_eps, auto_listen = file_listen, False
        else:
            listen_eps = [] if auto_listen else parse_endpoints(listen, "listen")
        if mode == "client" and listen_eps:
            raise ConfigError("zenoh bus: mode=client cannot listen; drop listen= or use router")
        if mode == "client" and not connect_eps:
            raise ConfigError("zenoh bus: mode=client needs a connect= endpoint")
        check_endpoints(connect_eps, "connect", self.allow_remote)
        check_endpoints(listen_eps, "listen", self.allow_remote)
        return connect_eps, listen_eps, auto_listen and mode != "client"

    def _open(
        self,
        mode: str,
        listen: list[str],
        connect: list[str],
        auth: Auth | None = None,
        acl: Any = None,
        retry: bool = False,
    ) -> zenoh.Session:
        deadline = time.monotonic() + self.timeout_s
        while True:
            cfg = build_config(
                mode=mode,
                listen=listen,
                connect=connect,
                config_path=self.config_path,
                allow_remote=self.allow_remote,
                auth=auth,
                access_control=acl,
                lowlatency=self.lowlatency,
            )
            try:
                session = zenoh.open(cfg)
            except zenoh.ZError as exc:
                if retry and time.monotonic() < deadline:
                    time.sleep(0.05)  # the hub is not up yet: retry until open_timeout_s
                    continue
                who = f" as {auth.user}" if auth and auth.user else ""
                raise BusError(
                    f"zenoh bus {self.key} ({mode}{who}) could not open: listen="
                    f"{listen} connect={connect}: {zenoh_error_line(exc)}"
                ) from exc
            self.listen, self.connect = list(listen), list(connect)
            return session

    def open_explicit(
        self, connect: list[str], listen: list[str], auto: bool, mode: str
    ) -> tuple[zenoh.Session, str]:
        if auto:
            claim = next(
                (ep for ep in connect if ep.startswith("tcp/") and is_loopback_endpoint(ep)), None
            )
            if claim is not None:
                others = [ep for ep in connect if ep != claim]
                with contextlib.suppress(BusError):
                    return self._open("router", [claim], others), "router"
            if mode == "router":
                raise ConfigError("zenoh bus: mode=router needs listen= or a free tcp connect=")
            return self._open("client", [], connect, retry=True), "client"
        if mode == "client" or (mode == "auto" and not listen):
            return self._open("client", [], connect, retry=True), "client"
        return self._open("router", listen, [ep for ep in connect if ep not in listen]), "router"

    def open_mesh(self) -> tuple[zenoh.Session, str]:
        """Join (or make) the channel's private, authenticated mesh."""
        name = self.channel
        hub = mesh_mod.hub_for(name)
        if hub is not None:  # this process is the bench: hold the hub
            self.user = mesh_mod.HUB_USER
            self.owners = hub.mesh.owners
            fd = users_file(dict(hub.users))
            try:
                auth = Auth(self.user, hub.users[self.user], f"/proc/self/fd/{fd}")
                return self._open(
                    "router", [hub.mesh.endpoint], [], auth, hub.access_control
                ), "router"
            finally:
                os.close(fd)
        secret = mesh_mod.node_secret(name)
        if secret is not None:  # a node the bench started
            self.user = secret.credential.user
            self.owners = secret.owners
            auth = Auth(self.user, secret.credential.password)
            return self._open("client", [], [secret.endpoint], auth, retry=True), "client"
        with mesh_mod.channel_lock(name):
            found = mesh_mod.load(name)
            if found is None:
                session = self._make_adhoc_mesh()
                self.joined = self.made_mesh
                return session, "router"
        self.joined = found
        credential = found.roles.get(self.node or "", found.tool)
        if credential is not found.tool:  # an external node of a bench run
            self.owners = found.owners
        self.user = credential.user
        auth = Auth(credential.user, credential.password)
        return self._open("client", [], [found.endpoint], auth, retry=True), "client"

    def _make_adhoc_mesh(self) -> zenoh.Session:
        """No bench, no mesh yet: this bus becomes the hub of a new one (tool credential)."""
        password = mesh_mod.new_password()
        fd = users_file({mesh_mod.TOOL_USER: password})
        last: BusError | None = None
        try:
            for _ in range(5):  # the free port may be taken between probe and bind
                endpoint = mesh_mod.free_loopback_endpoint()
                auth = Auth(mesh_mod.TOOL_USER, password, f"/proc/self/fd/{fd}")
                try:
                    session = self._open("router", [endpoint], [], auth)
                except BusError as exc:
                    last = exc
                    continue
                made = mesh_mod.Mesh(
                    self.channel,
                    endpoint,
                    os.getpid(),
                    mesh_mod.Credential(mesh_mod.TOOL_USER, password),
                )
                mesh_mod.publish(made)
                self.made_mesh = made
                return session
        finally:
            os.close(fd)
        raise last or BusError(f"zenoh bus {self.key}: no free loopback port")
