"""Where a campaign's wall time goes: its steps as seconds since its process started.

``campaign.json`` keeps them (``phases``) with the CPU time of the client process (its threads
run the LocalCluster's scheduler and nannies too) and of the cells in their hosts, so that a slow
campaign says what was slow: the interpreter and imports, expanding the matrix, the cluster's
start, the wait for the first cell, the cells, the evidence, the tables, the report.
"""

from __future__ import annotations

import os
import resource
import time
from pathlib import Path


def process_age_s() -> float:
    """Seconds since this process started (``/proc/self/stat``), 0 when unknown."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        started_ticks = int(fields[19])  # field 22 of stat(5): starttime, in clock ticks
        uptime_s = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0.0
    return max(0.0, uptime_s - started_ticks / os.sysconf("SC_CLK_TCK"))


def cpu_s() -> float:
    """CPU time (user + system) of this process so far."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class Phases:
    """Named moments of a campaign, in seconds since its process started, and the CPU time
    the client process had used by then."""

    def __init__(self) -> None:
        self._origin = time.perf_counter() - process_age_s()
        self.marks: dict[str, float] = {}
        self.cpu_marks: dict[str, float] = {}

    def now_s(self) -> float:
        return time.perf_counter() - self._origin

    def mark(self, name: str) -> None:
        self.marks[name] = round(self.now_s(), 3)
        self.cpu_marks[name] = round(cpu_s(), 3)

    def at_epoch(self, name: str, epoch_s: float) -> None:
        """A moment given in seconds since the epoch (a worker's event: on another machine,
        as far apart as the two clocks)."""
        self.marks[name] = round(self.now_s() - (time.time() - epoch_s), 3)
