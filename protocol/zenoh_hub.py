"""``python -m protocol.zenoh_hub``: a zenoh router that CAN-over-zenoh buses can meet at.

One responsibility: hold a hub until SIGINT/SIGTERM, so that a mesh outlives every bus on it.

- ``--channel NAME`` (default): the channel's private mesh (``protocol.interfaces.zenoh.mesh``):
  an ephemeral loopback port and a fresh credential, published in the per-user runtime
  directory for the buses of this user, removed at exit.
- ``--listen ENDPOINT``: a router on endpoints you choose (``connect=`` buses meet there);
  authentication and TLS come from ``--config``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence

import zenoh

from protocol.errors import HilError
from protocol.interfaces.zenoh.bus import ZenohBus
from protocol.interfaces.zenoh.config import build_config, check_endpoints, parse_endpoints
from protocol.interfaces.zenoh.wire import PRESENCE_PREFIX, ROSTER_PREFIX


class _Roster:
    """Which buses are on which channel, as the hub sees them; answers buses opening."""

    def __init__(self, session: zenoh.Session) -> None:
        self._zid = str(session.zid())
        self._lock = threading.Lock()
        self._by_channel: dict[str, set[str]] = {}
        self._sub = session.liveliness().declare_subscriber(
            f"{PRESENCE_PREFIX}/*/*",
            zenoh.handlers.Callback(self._on_presence, indirect=False),
            history=True,
        )
        self._queryable = session.declare_queryable(
            f"{ROSTER_PREFIX}/*/*", zenoh.handlers.Callback(self._on_query, indirect=False)
        )

    def _on_presence(self, sample: zenoh.Sample) -> None:
        *_, channel, zid = str(sample.key_expr).split("/")
        with self._lock:
            buses = self._by_channel.setdefault(channel, set())
            if sample.kind == zenoh.SampleKind.PUT:
                buses.add(zid)
            else:
                buses.discard(zid)

    def _on_query(self, query: zenoh.Query) -> None:
        channel = str(query.key_expr).split("/")[-2]
        with self._lock:
            roster = sorted(self._by_channel.get(channel, set()))
        query.reply(f"{ROSTER_PREFIX}/{channel}/{self._zid}", json.dumps(roster))

    def close(self) -> None:
        self._queryable.undeclare()  # type: ignore[no-untyped-call]
        self._sub.undeclare()  # type: ignore[no-untyped-call]


def run_hub(
    listen: Sequence[str],
    connect: Sequence[str],
    config_path: str | None,
    allow_remote: bool,
    stop: threading.Event,
) -> None:
    """Open the router and block until ``stop`` is set."""
    check_endpoints(listen, "listen", allow_remote)
    check_endpoints(connect, "connect", allow_remote)
    cfg = build_config(
        mode="router",
        listen=listen,
        connect=connect,
        config_path=config_path,
        allow_remote=allow_remote,
    )
    with zenoh.open(cfg) as session:
        roster = _Roster(session)
        print(f"zenoh hub {session.zid()} listening on {','.join(listen)}", flush=True)
        stop.wait()
        roster.close()


def hold_channel(channel: str, stop: threading.Event) -> None:
    """Hold the private mesh of ``channel`` until ``stop`` is set."""
    with ZenohBus(channel) as bus:
        if bus.mode != "router":
            raise HilError(f"channel {channel!r} already has a hub ({bus.connect_endpoints[0]})")
        print(
            f"zenoh hub {bus.zid} holds channel {channel} on {bus.listen_endpoints[0]}", flush=True
        )
        stop.wait()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m protocol.zenoh_hub", description=__doc__)
    parser.add_argument("--channel", default="shield_hil", help="hold this channel's mesh")
    parser.add_argument("--listen", default=None, help="endpoint(s), comma-separated")
    parser.add_argument("--connect", default="none", help="endpoint(s) of other routers")
    parser.add_argument("--config", default=None, help="zenoh JSON5 config file (TLS, ACL)")
    parser.add_argument("--allow-remote", action="store_true", help="permit non-loopback endpoints")
    args = parser.parse_args(argv)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        if args.listen is None:
            hold_channel(args.channel, stop)
        else:
            run_hub(
                parse_endpoints(args.listen, "listen"),
                parse_endpoints(args.connect, "connect"),
                args.config,
                args.allow_remote,
                stop,
            )
    except (HilError, zenoh.ZError) as exc:
        hint = " (for the hub: --allow-remote)" if "allow_remote" in str(exc) else ""
        print(f"zenoh hub: {exc}{hint}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
