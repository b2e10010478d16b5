"""Sender binding: every message id of a bench mesh has one owner node.

The owner of a frame id is the DBC sender of the message, when that node is on the run's roster.
A received frame on an owned id whose key names another node (``wire.sender_of``) is *foreign*:
it is dropped before anything decodes it and counted per message with the sessions it came from.
The key's node part is the user the hub authenticated (its access control refuses any other), so
a process holding only the tool credential cannot pass for a node. Frames on ids nobody owns
(unknown to the DBC) are delivered, and a bus that only listens is never counted.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Mapping
from typing import Any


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
    """Decides per frame, counts the foreign ones. Thread-safe (zenoh calls from its threads)."""

    MAX_SOURCES = 16  # sessions remembered per message (the count keeps going)

    def __init__(self, owners: Mapping[int, tuple[str, str]]) -> None:
        self._owners = dict(owners)
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._sources: dict[str, list[str]] = {}

    def accept(self, frame_id: int, extended: bool, node: str, zid: str) -> bool:
        """False (and counted) for a frame on an owned id sent by any other node."""
        owner = None if extended else self._owners.get(frame_id)
        if owner is None or owner[0] == node:
            return True
        name = owner[1]
        session = f"{node}/{zid}"
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + 1
            sources = self._sources.setdefault(name, [])
            if session not in sources and len(sources) < self.MAX_SOURCES:
                sources.append(session)
        return False

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def sources(self) -> dict[str, list[str]]:
        with self._lock:
            return {name: list(s) for name, s in self._sources.items()}
