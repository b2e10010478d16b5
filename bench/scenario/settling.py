"""What settled means: the tolerance bands and the one rule of settling.

A run has settled at the first sample after which |e| stays inside the band to the end *and* at
least a dwell (``[expect] settle_dwell_s``, default 5 s) of the run remains after it. Metrics,
claims, reports and campaign tables all read :func:`settle_index`; the recorder draws the bands.
"""

from __future__ import annotations

import numpy as np

#: |e| inside this band is settled (mm)
SETTLE_BAND_MM = 0.5
#: the site tolerance of the paper's section 5 (mm)
SITE_TOLERANCE_MM = 2.0
#: settled only with at least this much of the run left after it (s)
SETTLE_DWELL_S = 5.0


def settle_index(
    t_s: np.ndarray, error_mm: np.ndarray, band_mm: float, dwell_s: float = SETTLE_DWELL_S
) -> int | None:
    """Index from which |e| < band to the end *and* at least ``dwell_s`` of the run remains
    after it; None otherwise (never settled). The one rule of settling: metrics, claims,
    reports and campaign tables all read it. NaN samples (no feedback) are left out first."""
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(error_mm, dtype=float)
    ok = np.isfinite(e)
    t, e = t[ok], e[ok]
    if e.size == 0:
        return None
    outside = np.flatnonzero(np.abs(e) >= band_mm)
    idx = 0 if outside.size == 0 else int(outside[-1] + 1)
    if idx >= e.size or t[-1] - t[idx] < dwell_s - 1e-9:
        return None
    return idx
