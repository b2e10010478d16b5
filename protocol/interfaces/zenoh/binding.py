"""Sender binding: a session sends only on its own literal key, every owned id has one node.

A frame is let in only when both hold:

- its key is literally ``shield_hil/can/<channel>/<node>/<zid>`` (``wire.sender_of``): no
  wildcard chunk (``*``, ``$*``, ``**``), this channel and no other, a node of the mesh, and the
  zid of the sample's source when zenoh says who that is. On a bench mesh the hub's access
  control lets only the session authenticated as ``<node>`` put under ``.../<node>/**`` and
  passes on to the other sessions only keys whose role chunk is plain, so the node part is the
  user the hub authenticated.
- the frame's id is not owned by another node. The owner of an id is the DBC sender of the
  message, when that node is on the run's roster; ids nobody owns (unknown to the DBC) are
  anyone's.

Anything else is *foreign*: dropped before anything decodes it and counted per message with the
sessions it came from (``node/zid``, or the whole key when the key itself is not a sender's).
A bus that only listens is never counted.
"""

from __future__ import annotations

import threading
from collections.abc import Collection, Iterable, Mapping
from typing import Any, Final

from protocol.interfaces.zenoh.wire import sender_of

#: the message name of a foreign sample whose payload is not a frame of the wire format
MALFORMED: Final = "malformed"
#: characters of a foreign key kept to name its sender
KEY_SHOWN: Final = 160


def owners_from_dbc(db: Any, roster: Iterable[str]) -> dict[int, tuple[str, str]]:
    """``{frame id: (node, message)}`` for every DBC message whose sender is on ``roster``
    (node names compared case-insensitively; returned lower-case)."""
    nodes = {name.lower() for name in roster}
    owners: dict[int, tuple[str, str]] = {}
    for message in db.messages:
        senders = [s.lower() for s in message.senders if s.lower() in nodes]
        if len(senders) == 1:
            owners[message.frame_id] = (senders[0], message.name)
    return owners


class SenderBinding:
    """Decides per sample and frame, counts the foreign ones. Thread-safe (zenoh calls from its
    threads).

    :param channel: the bus's channel (a key of any other is foreign).
    :param owners: ``{frame id: (node, message)}``; empty: every id is anyone's.
    :param nodes: the node names a key may carry (``None``: any plain name).
    """

    MAX_SOURCES = 16  # sessions remembered per message (the count keeps going)

    def __init__(
        self,
        channel: str,
        owners: Mapping[int, tuple[str, str]],
        nodes: Collection[str] | None = None,
    ) -> None:
        self.channel = channel
        self._owners = dict(owners)
        self._nodes = None if nodes is None else frozenset(nodes)
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._sources: dict[str, list[str]] = {}

    def sender(self, key: str, source_zid: str | None = None) -> tuple[str, str] | None:
        """``(node, zid)`` when ``key`` is one a session may send on (``source_zid``: the
        sample's source as zenoh reports it, if it does); None: every frame of it is foreign."""
        found = sender_of(key, self.channel)
        if found is None or (self._nodes is not None and found[0] not in self._nodes):
            return None
        if source_zid is not None and source_zid != found[1]:
            return None
        return found

    def accept(self, frame_id: int, extended: bool, node: str, zid: str) -> bool:
        """False (and counted) for a frame on an owned id sent by any other node."""
        owner = None if extended else self._owners.get(frame_id)
        if owner is None or owner[0] == node:
            return True
        self._count(owner[1], f"{node}/{zid}", 1)
        return False

    def refuse(self, ids: list[tuple[int, bool]] | None, key: str, source_zid: str | None) -> None:
        """Count every frame of a sample on a key no session may send on (``ids``: its frames,
        None when the payload is not a frame), naming the key (and zenoh's source, if any)."""
        shown = key if len(key) <= KEY_SHOWN else key[:KEY_SHOWN] + "..."
        source = shown if source_zid is None else f"{shown} from {source_zid}"
        if ids is None:
            self._count(MALFORMED, source, 1)
            return
        per_name: dict[str, int] = {}
        for frame_id, extended in ids:
            name = self._name(frame_id, extended)
            per_name[name] = per_name.get(name, 0) + 1
        for name, count in per_name.items():
            self._count(name, source, count)

    def _name(self, frame_id: int, extended: bool) -> str:
        if extended:
            return f"0x{frame_id:08X}"
        owner = self._owners.get(frame_id)
        return owner[1] if owner is not None else f"0x{frame_id:03X}"

    def _count(self, name: str, source: str, count: int) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + count
            sources = self._sources.setdefault(name, [])
            if source not in sources and len(sources) < self.MAX_SOURCES:
                sources.append(source)

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def sources(self) -> dict[str, list[str]]:
        with self._lock:
            return {name: list(s) for name, s in self._sources.items()}
