"""Running one campaign cell on a Dask worker, and reading what a run left.

The worker writes the cell's scenario (and the files it names: a user's rig file, a controller
datasheet) into a private scratch folder and hands the cell to its warm host
(:mod:`bench.campaign.host`), a long-lived process that imported the bench once and runs the
cell through the runner of ``bench run``. The run folder goes back to the client as zip bytes
with the exit code and ``summary.json``: workers need no folder shared with the client.

A cell that runs past its timeout gets SIGINT (the run then writes its summary), then SIGKILL for
the host's whole process group; a host that dies (a crash, the kernel's OOM killer), that was
stopped, or that grew past :data:`HOST_RSS_MAX_BYTES` is replaced by a fresh one before the next
cell, so a cell that crashes, hangs or leaks costs only itself.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from bench.campaign.cells import CellSpec

STOP_GRACE_S = 10.0  # SIGINT to SIGKILL: the bench writes its summary on Ctrl-C
HOST_START_S = 300.0  # liveness guard of a host's start (its imports)
HOST_RSS_MAX_BYTES = 1536 * 2**20  # a host that grew past this after a cell is replaced
HOST_CELLS_MAX = 1000  # and one that ran this many cells
LOG_NAME = "campaign-cell.log"
HOST_LOG = "cell-host.log"
EVENT_TOPIC = "bench-campaign"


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
    identity: dict[str, str] = field(default_factory=dict)  # the worker's version, DBC hash
    cpu_s: float | None = None  # CPU time of the run in its host (None: the host died)


@dataclass(frozen=True)
class HostResult:
    """How one request to a host ended."""

    exit_code: int | None  # the run's exit code, or minus the signal that killed the host
    timed_out: bool
    pid: int | None
    cpu_s: float | None = None  # the request's CPU time in the host, when it answered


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


def _kill_group(pgid: int, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


class CellHost:
    """One warm host process (:mod:`bench.campaign.host`) and the connection to it."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        ours, theirs = socket.socketpair()
        self.log_path = folder / HOST_LOG
        with self.log_path.open("ab") as log:
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "bench.campaign.host",
                    str(theirs.fileno()),
                    str(os.getpid()),
                ],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                pass_fds=(theirs.fileno(),),
                start_new_session=True,  # its own process group: a cell is stopped as a whole
            )
        theirs.close()
        self.conn = Connection(os.dup(ours.fileno()))
        ours.close()
        self.cells = 0
        self.rss_bytes = 0
        self.ready: dict[str, Any] = {}
        if not self.conn.poll(HOST_START_S):
            self.close()
            raise RuntimeError(f"the cell host did not start within {HOST_START_S:g} s")
        try:
            self.ready = self.conn.recv()
        except (EOFError, OSError) as err:
            code = self.proc.wait()
            tail = self.log_path.read_text(errors="replace")[-2000:]
            raise RuntimeError(f"the cell host exited with {code} at its start: {tail}") from err

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def usable(self) -> bool:
        return (
            self.proc.poll() is None
            and self.rss_bytes <= HOST_RSS_MAX_BYTES
            and self.cells < HOST_CELLS_MAX
        )

    def request(self, req: dict[str, Any], timeout_s: float) -> HostResult:
        """Send ``req``; wait at most ``timeout_s`` (then SIGINT, then SIGKILL the group)."""
        self.cells += 1
        try:
            self.conn.send(req)
        except OSError:
            return self._died(timed_out=False)
        if self.conn.poll(timeout_s):
            try:
                reply = self.conn.recv()
            except (EOFError, OSError):
                return self._died(timed_out=False)
            self.rss_bytes = int(reply.get("rss_bytes") or 0)
            cpu = reply.get("cpu_s")
            return HostResult(int(reply["exit_code"]), False, self.pid, cpu)
        _kill_group(self.pid, signal.SIGINT)  # the run writes its summary and returns
        code: int | None = None
        if self.conn.poll(STOP_GRACE_S):
            with contextlib.suppress(EOFError, OSError):
                code = int(self.conn.recv()["exit_code"])
        self.close()  # a host that was stopped is not trusted with another cell
        return HostResult(code if code is not None else self.proc.returncode, True, self.pid)

    def _died(self, *, timed_out: bool) -> HostResult:
        try:
            code = self.proc.wait(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            code = None
        self.close()
        return HostResult(code if code is not None else self.proc.returncode, timed_out, self.pid)

    def close(self) -> None:
        """End the host and whatever is left of its process group."""
        with contextlib.suppress(OSError):
            self.conn.close()
        _kill_group(self.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=30)


_IDLE: list[CellHost] = []  # this worker's warm hosts not running a cell now
_STARTING = [0]  # hosts being started in the background (warm_up)
_POOL = threading.Condition()


def _start_host(folder: Path) -> CellHost:
    return CellHost(folder / f"host-{uuid.uuid4().hex[:8]}")


@contextlib.contextmanager
def warm_host(folder: Path) -> Iterator[CellHost]:
    """A warm host of this worker for one request: an idle one, one being warmed up, or a new
    one; back to the pool after, unless it died, was stopped or is spent."""
    host: CellHost | None = None
    with _POOL:
        deadline = time.monotonic() + HOST_START_S
        while not _IDLE and _STARTING[0] > 0 and time.monotonic() < deadline:
            _POOL.wait(timeout=1.0)
        while _IDLE and host is None:
            host = _IDLE.pop()
            if not host.usable:
                host.close()
                host = None
    if host is None:
        host = _start_host(folder)
    try:
        yield host
    finally:
        with _POOL:
            if host.usable:
                _IDLE.append(host)
            else:
                host.close()
            _POOL.notify_all()


def warm_up(hosts: int = 1) -> int:
    """Start ``hosts`` warm hosts on this worker in the background (the campaign's worker
    plugin calls it as the worker starts), so that the first cells find them ready; returns at
    once with how many it started."""
    folder = _scratch_dir()

    def start() -> None:
        try:
            host: CellHost | None = _start_host(folder)
        except RuntimeError:
            host = None
        with _POOL:
            _STARTING[0] -= 1
            if host is not None:
                _IDLE.append(host)
            _POOL.notify_all()

    with _POOL:
        wanted = max(0, hosts - len(_IDLE) - _STARTING[0])
        _STARTING[0] += wanted
    for _ in range(wanted):
        threading.Thread(target=start, name="bench-host-warm-up", daemon=True).start()
    return wanted


def read_json(path: Path) -> dict[str, Any] | None:
    """``path`` as a JSON object, or None when absent or unreadable (a crashed run)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def zip_folder(folder: Path, skip: tuple[str, ...] = ()) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file() and path.name not in skip:
                zf.write(path, path.relative_to(folder).as_posix())
    return buffer.getvalue()


def unpack_bundle(bundle: bytes | None, scratch: Path) -> list[str]:
    """The cell's shipped modules (zip bytes), unpacked once per worker; the folder for
    ``sys.path`` (none without a bundle)."""
    if not bundle:
        return []
    folder = scratch / f"bench-lib-{hashlib.sha256(bundle).hexdigest()[:16]}"
    if not folder.is_dir():
        part = scratch / f".{folder.name}.part-{uuid.uuid4().hex[:8]}"
        with zipfile.ZipFile(io.BytesIO(bundle)) as zf:
            zf.extractall(part)
        with contextlib.suppress(OSError):  # another thread unpacked it first
            part.rename(folder)
        shutil.rmtree(part, ignore_errors=True)
    return [str(folder)]


def command(spec: CellSpec, scenario_path: Path, run_dir: Path, bus: str) -> list[str]:
    """The ``bench run`` command line the cell is equivalent to (its summary's ``command``)."""
    cmd = [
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
        "--no-report",  # the campaign rebuilds the evidence of the worst cells afterwards
    ]
    return cmd if spec.records_rrd else [*cmd, "--no-rrd"]


def _mismatch(expected: dict[str, str], have: dict[str, Any]) -> str | None:
    for key, what in (("version", "shield-hil"), ("dbc_sha256", "DBC sha256")):
        if expected.get(key) and have.get(key) != expected[key]:
            return (
                f"could not run: this worker has {what} {have.get(key)}, the client "
                f"{expected[key]}; install the client's version on every worker"
            )
    return None


def run_cell(spec: CellSpec, bundle: bytes | None = None) -> CellOutput:
    """Run ``spec`` in this worker thread's warm host; never raises for a bad run."""
    _log_start(spec)
    started = time.perf_counter()
    scratch = _scratch_dir()
    work = Path(tempfile.mkdtemp(prefix=f"bench-cell-{spec.cell_id[:40]}-", dir=scratch))
    run_dir = work / "run"
    log_path = work / LOG_NAME
    try:
        for name, text in spec.files:  # what the scenario names beside itself
            (work / name).write_text(text, encoding="utf-8")
        scenario_path = work / "scenario.toml"
        scenario_path.write_text(spec.scenario.to_toml(), encoding="utf-8")
        bus = f"zenoh:campaign-{uuid.uuid4().hex[:12]}" if spec.bus == "zenoh" else spec.bus
        cmd = command(spec, scenario_path, run_dir, bus)
        log_path.write_text("$ " + " ".join(cmd) + "\n", encoding="utf-8")
        try:
            with warm_host(scratch) as host:
                identity = {k: str(host.ready.get(k)) for k in ("version", "dbc_sha256")}
                refused = _mismatch(spec.expect, identity)
                if refused:
                    with log_path.open("a") as log:
                        log.write(refused + "\n")
                    result = HostResult(None, False, None)
                else:
                    request = {
                        "kind": "run",
                        "scenario": str(scenario_path),
                        "controller": spec.controller,
                        "bus": bus,
                        "mode": spec.mode,
                        "seed": spec.seed,
                        "out": str(run_dir),
                        "rrd": spec.records_rrd,
                        "log": str(log_path),
                        "paths": unpack_bundle(bundle, scratch),
                        "argv": cmd,
                    }
                    result = host.request(request, spec.timeout_s)
        except RuntimeError as err:  # no host would start
            with log_path.open("a") as log:
                log.write(f"{err}\n")
            result, identity = HostResult(None, False, None), {}
        run_dir.mkdir(exist_ok=True)
        shutil.copyfile(log_path, run_dir / LOG_NAME)
        log_tail = log_path.read_text(encoding="utf-8", errors="replace")[-4000:]
        return CellOutput(
            cell_id=spec.cell_id,
            exit_code=result.exit_code,
            timed_out=result.timed_out,
            summary=read_json(run_dir / "summary.json"),
            wall_s=time.perf_counter() - started,
            worker=_worker_name(),
            pid=result.pid,
            log_tail=log_tail,
            folder_zip=zip_folder(run_dir),
            identity=identity,
            cpu_s=result.cpu_s,
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


@dataclass(frozen=True)
class EvidenceOutput:
    """The rebuilt evidence of one finished cell: its new files, as zip bytes."""

    cell_id: str
    exit_code: int | None
    files_zip: bytes
    log_tail: str


def rebuild_evidence(
    cell_id: str, folder_zip: bytes, rrd: bool, report: bool, timeout_s: float
) -> EvidenceOutput:
    """On a worker: ``run.rrd`` rebuilt from ``can.log`` and ``report.html`` of one run folder
    (sent as zip bytes); what was written comes back."""
    scratch = _scratch_dir()
    work = Path(tempfile.mkdtemp(prefix=f"bench-evidence-{cell_id[:40]}-", dir=scratch))
    try:
        folder = work / "run"
        with zipfile.ZipFile(io.BytesIO(folder_zip)) as zf:
            zf.extractall(folder)
        before = {p.relative_to(folder) for p in folder.rglob("*") if p.is_file()}
        log_path = work / LOG_NAME
        log_path.touch()
        try:
            with warm_host(scratch) as host:
                result = host.request(
                    {
                        "kind": "evidence",
                        "folder": str(folder),
                        "rrd": rrd,
                        "report": report,
                        "log": str(log_path),
                    },
                    timeout_s,
                )
            code = result.exit_code
        except RuntimeError as err:
            log_path.write_text(f"{err}\n", encoding="utf-8")
            code = None
        new = [p for p in folder.rglob("*") if p.is_file() and p.relative_to(folder) not in before]
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
            for path in new:
                zf.write(path, path.relative_to(folder).as_posix())
        return EvidenceOutput(
            cell_id, code, buffer.getvalue(), log_path.read_text(errors="replace")[-2000:]
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


def worker_identity() -> dict[str, str]:
    """The package version and DBC hash of the worker this runs on (``client.run``)."""
    from bench.campaign.host import identity

    return identity()
