"""What happened in a run, as events at their times: the changes a reader of the viewer or the
report looks for. Pure: the per-step series (``series.npz``) and ``summary.json`` in, events out.

- the error's first entry into the settle band, and the moment it settled for good (the rule of
  :func:`bench.scenario.settling.settle_index`);
- after the first entry: every exit from and return into the 2 mm site tolerance, and into the
  settle band (at most :data:`MAX_CROSSINGS` of each, then how many more);
- each episode at a thrust bound (``saturation``: 1 lower, 2 upper), with its length;
- each fault the scenario injects with a time window (``from_s``/``until_s``), when it starts
  and ends; a safe-stop of the rig (an interlock) with its reason;
- the verdict's reasons, each at the time it refers to (the settle time, the worst error after
  the first settle, the final window; otherwise the end of the run).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from bench.scenario.settling import SETTLE_BAND_MM, SETTLE_DWELL_S, SITE_TOLERANCE_MM, settle_index

#: crossings of one band listed one by one; beyond, one line says how many more
MAX_CROSSINGS: Final = 12
#: the final error is the mean |e| over the run's last seconds (bench.run.metrics)
FINAL_WINDOW_S: Final = 5.0


@dataclass(frozen=True)
class Event:
    """``level``: rerun's TextLog level (``INFO``, ``WARN``, ``ERROR``)."""

    t_s: float
    level: str
    text: str


def _episodes(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(first, last)]`` index ranges where ``mask`` holds."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _band_crossings(t: np.ndarray, e: np.ndarray, band_mm: float, name: str) -> Iterator[Event]:
    outside = np.abs(e) >= band_mm
    episodes = _episodes(outside)
    for n, (first, last) in enumerate(episodes):
        if n == MAX_CROSSINGS:
            yield Event(
                float(t[first]),
                "WARN",
                f"... and {len(episodes) - n} more exits from the {name}",
            )
            return
        peak = float(np.max(np.abs(e[first : last + 1])))
        yield Event(
            float(t[first]), "WARN", f"|e| left the {name} (peak {peak:.3g} mm in this excursion)"
        )
        if last + 1 < len(t):
            yield Event(float(t[last + 1]), "INFO", f"|e| back inside the {name}")


def error_events(t_s: np.ndarray, error_mm: np.ndarray, dwell_s: float) -> list[Event]:
    """First entry into the settle band, crossings after it, and settling for good."""
    ok = np.isfinite(error_mm)
    t, e = np.asarray(t_s, float)[ok], np.asarray(error_mm, float)[ok]
    if e.size == 0:
        return []
    out: list[Event] = []
    inside = np.flatnonzero(np.abs(e) < SETTLE_BAND_MM)
    if inside.size == 0:
        out.append(
            Event(float(t[-1]), "WARN", f"|e| never came inside the {SETTLE_BAND_MM:g} mm band")
        )
        return out
    first = int(inside[0])
    out.append(
        Event(float(t[first]), "INFO", f"|e| first inside the {SETTLE_BAND_MM:g} mm settle band")
    )
    after_t, after_e = t[first:], e[first:]
    out += _band_crossings(
        after_t, after_e, SITE_TOLERANCE_MM, f"{SITE_TOLERANCE_MM:g} mm site tolerance"
    )
    out += _band_crossings(after_t, after_e, SETTLE_BAND_MM, f"{SETTLE_BAND_MM:g} mm settle band")
    idx = settle_index(t, e, SETTLE_BAND_MM, dwell_s)
    if idx is not None:
        out.append(
            Event(
                float(t[idx]), "INFO", f"settled: |e| < {SETTLE_BAND_MM:g} mm from here to the end"
            )
        )
    else:
        out.append(Event(float(t[-1]), "WARN", "never settled (the rule: docs/hil.md)"))
    return out


def saturation_events(t_s: np.ndarray, saturation: np.ndarray) -> list[Event]:
    """Each episode at a thrust bound: its start (with its length) and its end."""
    sat = np.nan_to_num(np.asarray(saturation, float))
    t = np.asarray(t_s, float)
    out: list[Event] = []
    for code, bound in ((1, "lower"), (2, "upper")):
        for first, last in _episodes(sat == code):
            end_t = float(t[min(last + 1, len(t) - 1)])
            length = end_t - float(t[first])
            out.append(
                Event(
                    float(t[first]),
                    "WARN",
                    f"thrust at its {bound} bound (saturated) for {length:.2f} s",
                )
            )
            if last + 1 < len(t):
                out.append(Event(end_t, "INFO", f"thrust off its {bound} bound"))
    return out


def _fault_tables(node: Any, path: str) -> Iterator[tuple[str, Mapping[str, Any]]]:
    if isinstance(node, Mapping):
        if any(k in node for k in ("from_s", "until_s")):
            yield path, node
        for key, value in node.items():
            yield from _fault_tables(value, f"{path}.{key}")
    elif isinstance(node, list):
        for i, item in enumerate(node):
            yield from _fault_tables(item, f"{path}[{i}]")


def fault_events(faults: Mapping[str, Any], end_s: float) -> list[Event]:
    """Each fault with a time window: when it starts and when it ends."""
    out: list[Event] = []
    for path, table in _fault_tables(faults, "faults"):
        what = ", ".join(f"{k} = {v}" for k, v in table.items() if k not in ("from_s", "until_s"))
        start = table.get("from_s")
        until = table.get("until_s")
        if isinstance(start, int | float):
            out.append(Event(float(start), "WARN", f"fault injected: {path} ({what})"))
        if isinstance(until, int | float) and until <= end_s:
            out.append(Event(float(until), "INFO", f"fault ends: {path}"))
    return out


# a limit's reason names its metric last, "... exceeds its limit 20.0 s (settle_time_s)"; a run
# folder written before that named it first, "settle_time_s = 33.1 s exceeds 20.0 s"
_SETTLE_REASON = re.compile(r"^settle_time_s\b|\bsettle_time_s\)$")
_FIRST_SETTLE_REASON = re.compile(r"after it first\s+settled")
_FINAL_REASON = re.compile(r"^final_error_mm\b|\bfinal_error_mm\)$")


def reason_time(reason: str, t: np.ndarray, e: np.ndarray, metrics: Mapping[str, Any]) -> float:
    """The time a reason of the verdict refers to (the end of the run if none)."""
    end = float(t[-1]) if t.size else 0.0
    settle = metrics.get("settle_time_s")
    if _SETTLE_REASON.search(reason) and isinstance(settle, int | float):
        return float(settle)
    if _FIRST_SETTLE_REASON.search(reason):
        inside = np.flatnonzero(np.abs(e) < SETTLE_BAND_MM)
        if inside.size:
            after = np.abs(e[inside[0] :])
            return float(t[inside[0] + int(np.nanargmax(after))])
    if _FINAL_REASON.search(reason):
        return max(0.0, end - FINAL_WINDOW_S)
    return end


def run_story(
    series: Mapping[str, np.ndarray],
    summary: Mapping[str, Any],
    faults: Mapping[str, Any] | None = None,
    dwell_s: float = SETTLE_DWELL_S,
) -> list[Event]:
    """Every event of a run in time order: ``series`` as in ``series.npz``, ``summary`` as in
    ``summary.json``, ``faults`` the scenario's ``[faults]``, ``dwell_s`` its settle dwell."""
    t = np.asarray(series.get("t_s", np.zeros(0)), float)
    e = np.asarray(series.get("error_mm", np.full(t.shape, np.nan)), float)
    out: list[Event] = []
    out += error_events(t, e, dwell_s)
    if "saturation" in series:
        out += saturation_events(t, np.asarray(series["saturation"], float))
    end_s = float(t[-1]) if t.size else 0.0
    if faults:
        out += fault_events(faults, end_s)
    safety = summary.get("safety")
    if isinstance(safety, Mapping) and safety.get("safe_stop"):
        at = safety.get("at_s")
        why = safety.get("reason") or "no reason given"
        out.append(
            Event(
                float(at) if isinstance(at, int | float) else end_s,
                "ERROR",
                f"interlock: the rig entered safe-stop ({why})",
            )
        )
    metrics = summary.get("metrics") or {}
    outcome = str(summary.get("outcome", summary.get("verdict", "?")))
    ok = np.isfinite(e)
    for reason in summary.get("reasons", summary.get("failures")) or []:
        at = reason_time(str(reason), t[ok], e[ok], metrics)
        level = "ERROR" if outcome in ("fail", "error", "config-error") else "WARN"
        out.append(Event(at, level, f"{outcome.upper()}: {reason}"))
    out.append(Event(end_s, "INFO" if outcome == "pass" else "ERROR", f"verdict: {outcome}"))
    out = [ev for ev in out if math.isfinite(ev.t_s)]
    return sorted(out, key=lambda ev: ev.t_s)
