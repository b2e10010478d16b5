"""Who else is on a channel, as one :class:`~protocol.interfaces.zenoh.bus.ZenohBus` sees it.

Every bus holds a liveliness token ``<presence>/<channel>/<zid>`` and follows the others'; it
answers roster queries with the buses it sees. At open a bus asks the roster of every bus
already there and waits until it sees them too (declarations reach the hub a few ms after open;
frames sent before that would miss the newcomer).
"""

from __future__ import annotations

import json
import logging
import threading

import zenoh

from protocol.interfaces.zenoh.wire import ROSTER_PREFIX

LOG = logging.getLogger(__name__)


class Presence:
    """The set of live buses (zenoh ids) on ``channel``; ``zid`` is this bus's own."""

    def __init__(self, channel: str, zid: str, key: str = "") -> None:
        self.channel = channel
        self.zid = zid
        self.key = key or channel
        self._live: set[str] = set()
        self._changed = threading.Condition()

    def on_presence(self, sample: zenoh.Sample) -> None:
        """A token appeared (PUT) or went (DELETE)."""
        zid = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(zid)
            else:
                self._live.discard(zid)
            self._changed.notify_all()

    def on_roster_query(self, query: zenoh.Query) -> None:
        """Answer with every bus this one sees, itself included."""
        with self._changed:
            roster = sorted(self._live | {self.zid})
        query.reply(f"{ROSTER_PREFIX}/{self.channel}/{self.zid}", json.dumps(roster))

    def settle(self, session: zenoh.Session, timeout_s: float) -> None:
        """Wait until this bus sees every bus the others already see (or ``timeout_s``)."""
        expected: set[str] = set()
        try:
            replies = session.get(
                f"{ROSTER_PREFIX}/{self.channel}/*",
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=timeout_s,
            )
            for reply in replies:
                if reply.ok is not None:
                    expected.update(json.loads(reply.ok.payload.to_bytes()))
        except (zenoh.ZError, ValueError) as exc:
            LOG.debug("%s: roster query failed: %s", self.key, exc)
        expected.discard(self.zid)
        with self._changed:
            if not self._changed.wait_for(lambda: expected <= self._live, timeout_s):
                LOG.info(
                    "%s: %d bus(es) not yet seen after %.1f s",
                    self.key,
                    len(expected - self._live),
                    timeout_s,
                )

    def peers(self) -> set[str]:
        """Zenoh ids of the other buses on this channel."""
        with self._changed:
            return set(self._live) - {self.zid}

    def wait_for_peers(self, count: int, timeout_s: float) -> bool:
        """Block until at least ``count`` other buses are on this channel (or ``timeout_s``)."""
        with self._changed:
            return self._changed.wait_for(lambda: len(self._live - {self.zid}) >= count, timeout_s)
