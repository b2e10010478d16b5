"""Measurements on a run's series for the paper's claims: pure functions of :class:`Run` (mean
error in a window, saturation at the start, bound switches, first entry into a band, the
excursion after a change, when the load stepped) and how they are written in the claims table."""

from __future__ import annotations

import numpy as np

from bench.record.run_data import Run


def window(run: Run, key: str, t0: float, t1: float) -> np.ndarray:
    t = run.series["t_s"]
    y: np.ndarray = run.series[key][(t >= t0 - 1e-9) & (t < t1 - 1e-9)]
    return np.asarray(y[np.isfinite(y)])


def mean_abs_error(run: Run, t0: float, t1: float) -> float:
    e = window(run, "error_mm", t0, t1)
    return float(np.mean(np.abs(e))) if e.size else float("nan")


def saturated_at_start(run: Run, seconds: float = 5.0) -> float:
    """Fraction of the first ``seconds`` with the commanded thrust at its upper bound."""
    sat = window(run, "saturation", 0.0, seconds)
    return float(np.mean(sat == 2)) if sat.size else 0.0


def bound_switches_after(run: Run, t0: float) -> int:
    sat = window(run, "saturation", t0, float("inf"))
    at = sat[sat > 0]
    return int(np.count_nonzero(np.diff(at) != 0)) if at.size else 0


def first_within(run: Run, band_mm: float) -> float | None:
    """First time |e| < band (None: never)."""
    t, e = run.series["t_s"], np.abs(run.series["error_mm"])
    idx = np.flatnonzero(np.isfinite(e) & (e < band_mm))
    return float(t[idx[0]]) if idx.size else None


def excursion(run: Run, at_s: float, key: str = "error_mm", span_s: float = 10.0) -> float:
    """Signed peak of ``key`` - its mean over the second before ``at_s``, within ``span_s``."""
    before = window(run, key, at_s - 1.0, at_s)
    after = window(run, key, at_s, at_s + span_s)
    if not before.size or not after.size:
        return float("nan")
    d = after - float(np.mean(before))
    return float(d[np.argmax(np.abs(d))])


def load_step_s(run: Run) -> float | None:
    """When the soil load the bench commanded last changed (sim3: the 40 mm trigger)."""
    load = run.series["load_cmd_kN"]
    jumps = np.flatnonzero(np.abs(np.diff(load)) > 1.0)
    return float(run.series["t_s"][jumps[-1] + 1]) if jumps.size else None


def metric(run: Run, name: str) -> float | None:
    v = run.metrics.get(name)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def mm(x: float | None, digits: int = 3) -> str:
    return "never" if x is None else f"{x:.{digits}f}"


def secs(x: float | None) -> str:
    return "never" if x is None else f"{x:.2f} s"
