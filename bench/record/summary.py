"""``summary.json``: what a run was, what the bench measured, the outcome and its reasons.

Top-level keys every reader may rely on: ``outcome`` (``pass``, ``fail``, ``config-error``,
``error``, or ``running`` while the run is under way), ``reasons`` (one line each), ``metrics``
(flat: name -> number or null), ``scenario``, ``controller``, ``seed``. ``verdict`` and
``failures`` repeat ``outcome`` and ``reasons`` for older readers.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError

RUNNING = "running"
OUTCOMES = ("pass", "fail", "config-error", "error", RUNNING)


def read_summary(path: Path | str) -> dict[str, Any]:
    """A ``summary.json``, read: a JSON object.

    :raises ConfigError: one line: missing, unreadable, not JSON, nested beyond what the JSON
        reader takes, or not an object (the cause is the OSError when the file was unreadable).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise ConfigError(f"{path.parent}: not a run folder (no summary.json)") from err
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read: {err}") from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path}: not JSON: {err}") from err
    except RecursionError:
        raise ConfigError(f"{path}: nested too deep to be a run's summary") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def check_summary(data: dict[str, Any], path: Path | str) -> dict[str, Any]:
    """``data`` if it has the shape every reader relies on (see the module docstring):
    ``metrics`` a table of numbers or null, ``outcome`` one of :data:`OUTCOMES`, ``reasons`` a
    list of text.

    :raises ConfigError: the first key that is not so, with what was found.
    """
    metrics = data.get("metrics", {})
    if not isinstance(metrics, dict):
        raise ConfigError(f"{path}: metrics: {_short(metrics)} is not a table of numbers")
    for name, value in metrics.items():
        if value is not None and (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ConfigError(f"{path}: metrics.{name}: {_short(value)} is not a number or null")
    outcome = data.get("outcome", data.get("verdict"))
    if outcome is not None and outcome not in OUTCOMES:
        raise ConfigError(f"{path}: outcome: {_short(outcome)} is not one of {list(OUTCOMES)}")
    reasons = data.get("reasons", data.get("failures", []))
    if not isinstance(reasons, list) or not all(isinstance(r, str) for r in reasons):
        raise ConfigError(f"{path}: reasons: {_short(reasons)} is not a list of text")
    return data


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def stats(values: Iterable[float]) -> dict[str, float | int | None]:
    import numpy as np  # only when a run is judged: the summary is read at start-up too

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
