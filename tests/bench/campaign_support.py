"""Tiny scenarios and campaign files for the campaign tests, and a law that kills its run.

``CrashLaw`` is loaded by a cell's ``bench run`` as ``--controller
tests.bench.campaign_support:CrashLaw``: building it SIGKILLs its process group, which a
campaign cell has to itself (the bench run and every process it started): a crashed run, not a
failed DUT. Never use it outside a campaign cell.
"""

from __future__ import annotations

import os
import signal
import subprocess
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tests import support
from tests.support import scenario_toml

CRASH_LAW = "tests.bench.campaign_support:CrashLaw"


class CrashLaw:
    name = "crash"

    @classmethod
    def from_config(cls, plant: Any, gains: Mapping[str, Any]) -> CrashLaw:
        os.killpg(os.getpgid(0), signal.SIGKILL)
        raise AssertionError("unreachable")

    def initial_state(self, measurement: Any, reference: Any) -> None:
        raise AssertionError("unreachable")

    def step(self, state: Any, measurement: Any, reference: Any) -> Any:
        raise AssertionError("unreachable")


class KillWorkerLaw(CrashLaw):
    """Building it SIGKILLs the Dask worker process that runs this cell (the nearest ancestor
    made by multiprocessing's fork server or spawn, or ``dask worker``): every worker that
    tries the cell dies."""

    name = "kill-worker"

    @classmethod
    def from_config(cls, plant: Any, gains: Mapping[str, Any]) -> CrashLaw:
        import psutil

        for ancestor in psutil.Process().parents():
            cmdline = " ".join(ancestor.cmdline())
            markers = ("multiprocessing.forkserver", "multiprocessing.spawn", "dask worker")
            if any(marker in cmdline for marker in markers):
                ancestor.kill()
                break
        os.killpg(os.getpgid(0), signal.SIGKILL)
        raise AssertionError("unreachable")


KILL_WORKER_LAW = "tests.bench.campaign_support:KillWorkerLaw"
__all__ = ["CRASH_LAW", "KILL_WORKER_LAW", "bench", "scenario_toml", "write_matrix_campaign"]


def write_matrix_campaign(folder: Path) -> Path:
    """2 scenarios x 2 controllers x 2 seeds x 2 plants = 16 cells, all expected to pass."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tiny_a.toml").write_text(scenario_toml("tiny_a"))
    (folder / "tiny_b.toml").write_text(scenario_toml("tiny_b", load_kN=100.0))
    path = folder / "matrix.toml"
    path.write_text(
        textwrap.dedent("""\
        name = "matrix"
        description = "2 x 2 x 2 x 2"
        scenarios = ["tiny_a.toml", "tiny_b.toml"]
        controllers = ["pid", "lugre-tuned"]
        seeds = [1, 2]
        rrd = false
        cell_timeout_s = 300
        [[perturb]]
        name = "nominal"
        [[perturb]]
        name = "soft-friction"
        "friction.sigma2_N_s_per_m" = 0.5
        """)
    )
    return path


def bench(*args: str, timeout_s: float = 400.0) -> subprocess.CompletedProcess[str]:
    """``python -m bench ARGS`` in a subprocess, bounded."""
    return support.bench(*args, timeout_s=timeout_s)
