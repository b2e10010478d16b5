"""Running one campaign cell on a Dask worker, and reading what a run left.

The worker writes the cell's scenario (and perturbed rig file) into a private scratch folder,
runs ``python -m bench run`` there as a subprocess in its own process group, and returns the
run folder to the client as zip bytes with the exit code and ``summary.json``: workers need no
folder shared with the client. A cell that runs past its timeout gets SIGINT (the bench then
writes its summary), then SIGKILL for the whole group; the subprocess also dies with its worker
(``PR_SET_PDEATHSIG``), so a killed worker leaves no orphan run behind.
"""

from __future__ import annotations

import ctypes
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.campaign.cells import CellSpec

STOP_GRACE_S = 10.0  # SIGINT to SIGKILL: the bench writes its summary on Ctrl-C
LOG_NAME = "campaign-cell.log"
EVENT_TOPIC = "bench-campaign"
_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class CellOutput:
    """What a worker sends back for one cell."""

    cell_id: str
    exit_code: int | None  # None: no process ran; negative: killed by that signal
    timed_out: bool
    summary: dict[str, Any] | None
    wall_s: float
    worker: str
    pid: int | None
    log_tail: str
    folder_zip: bytes


def _libc_prctl() -> Any:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _libc_prctl() if sys.platform.startswith("linux") else None


def _die_with_parent(parent_pid: int) -> Any:
    """A ``preexec_fn``: the child gets SIGKILL when the worker thread that started it dies."""

    def preexec() -> None:
        if _PRCTL is not None:
            _PRCTL(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
        if os.getppid() != parent_pid:  # the worker died between fork and prctl
            os._exit(3)

    return preexec


def _scratch_dir() -> Path:
    """The worker's own folder (Dask purges those of dead workers), else the temp folder."""
    try:
        from distributed import get_worker

        return Path(get_worker().local_directory)
    except (ImportError, ValueError):
        return Path(tempfile.gettempdir())


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def _log_start(spec: CellSpec) -> None:
    try:
        from distributed import get_worker

        worker = get_worker()
        key = str(worker.get_current_task())
        event = {"event": "start", "cell": spec.cell_id, "key": key, "worker": worker.address}
        worker.log_event(EVENT_TOPIC, event)
    except (ImportError, ValueError):
        pass


def command(spec: CellSpec, scenario_path: Path, run_dir: Path) -> list[str]:
    """The ordinary ``bench run`` of a cell (zenoh cells on a channel of their own)."""
    bus = spec.bus
    if bus == "zenoh":
        bus = f"zenoh:campaign-{uuid.uuid4().hex[:12]}"
    cmd = [
        sys.executable,
        "-m",
        "bench",
        "run",
        str(scenario_path),
        "--controller",
        spec.controller,
        "--bus",
        bus,
        "--mode",
        spec.mode,
        "--seed",
        str(spec.seed),
        "--out",
        str(run_dir),
        "--quiet",
        "--no-report",  # the campaign report writes the single-run reports of the worst cells
    ]
    return cmd if spec.rrd else [*cmd, "--no-rrd"]


def _kill_group(pgid: int, sig: signal.Signals) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _stop_group(proc: subprocess.Popen[bytes]) -> None:
    """SIGINT to the cell's process group, then SIGKILL to what is left of the group."""
    _kill_group(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        pass
    _kill_group(proc.pid, signal.SIGKILL)  # the bench and any node process it started
    proc.wait()


def read_json(path: Path) -> dict[str, Any] | None:
    """``path`` as a JSON object, or None when absent or unreadable (a crashed run)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def zip_folder(folder: Path) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(folder).as_posix())
    return buffer.getvalue()


def run_cell(spec: CellSpec) -> CellOutput:
    """Run ``spec`` as one ``bench run`` subprocess here; never raises for a bad run."""
    _log_start(spec)
    started = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix=f"bench-cell-{spec.cell_id[:40]}-", dir=_scratch_dir()))
    run_dir = work / "run"
    for name, text in spec.files:  # what the scenario names beside itself
        (work / name).write_text(text, encoding="utf-8")
    scenario_path = work / "scenario.toml"
    scenario_path.write_text(spec.scenario.to_toml(), encoding="utf-8")
    cmd = command(spec, scenario_path, run_dir)
    log_path = work / LOG_NAME
    timed_out, exit_code, pid = False, None, None
    try:
        with log_path.open("wb") as log:
            log.write(("$ " + " ".join(cmd) + "\n").encode())
            log.flush()
            proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=_die_with_parent(os.getpid()),
            )
            pid = proc.pid
            try:
                exit_code = proc.wait(timeout=spec.timeout_s)
            except subprocess.TimeoutExpired:
                timed_out = True
                _stop_group(proc)
                exit_code = proc.wait()
        run_dir.mkdir(exist_ok=True)
        shutil.copyfile(log_path, run_dir / LOG_NAME)
        log_tail = log_path.read_text(encoding="utf-8", errors="replace")[-4000:]
        return CellOutput(
            cell_id=spec.cell_id,
            exit_code=exit_code,
            timed_out=timed_out,
            summary=read_json(run_dir / "summary.json"),
            wall_s=time.perf_counter() - started,
            worker=_worker_name(),
            pid=pid,
            log_tail=log_tail,
            folder_zip=zip_folder(run_dir),
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
