"""``summary.json``: what a run was, what the bench measured, the outcome and its reasons.

Top-level keys every reader may rely on: ``outcome`` (``pass``, ``fail``, ``config-error``,
``error``, or ``running`` while the run is under way), ``reasons`` (one line each), ``metrics``
(flat: name -> number or null), ``scenario``, ``controller``, ``seed``. ``verdict`` and
``failures`` repeat ``outcome`` and ``reasons`` for older readers.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np


def stats(values: Iterable[float]) -> dict[str, float | int | None]:
    arr = np.asarray(list(values), dtype=float)
    if arr.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {
        "p50": round(float(np.percentile(arr, 50)), 3),
        "p99": round(float(np.percentile(arr, 99)), 3),
        "max": round(float(arr.max()), 3),
        "n": int(arr.size),
    }


def with_outcome(summary: dict[str, Any], outcome: str, reasons: list[str]) -> dict[str, Any]:
    return {
        **summary,
        "outcome": outcome,
        "reasons": list(reasons),
        "verdict": outcome,
        "failures": list(reasons),
    }


def frames_section(sent: int, received: int, recorder: Any, missed_steps: int) -> dict[str, Any]:
    rx = recorder.receiver.stats
    node_drops = {  # the nodes' own counts, from their last heartbeat
        node.lower(): {
            key: int(recorder.last.get(f"Heartbeat_{node}.{key}", 0))
            for key in ("CrcErrors", "CounterErrors", "RejectedFrames")
        }
        for node in ("Rig", "Controller")
    }
    return {
        "sent": sent,
        "received": received,
        "logged": recorder.can_log.count,
        "by_message": dict(recorder.frames_by_message),
        "dropped": {"bench": rx.as_dict(), **node_drops},
        "missed_steps": missed_steps,
        "writer": recorder.writer.as_dict(),
    }


def safety_section(
    safe_stop_step: int | None, reason: str | None, period_s: float
) -> dict[str, Any]:
    return {
        "safe_stop": safe_stop_step is not None,
        "at_s": None if safe_stop_step is None else round(safe_stop_step * period_s, 4),
        "at_step": safe_stop_step,
        "reason": reason,
    }
