"""A warm cell host: one long-lived process that imported the bench once and runs cells in turn.

A Dask worker keeps one host per worker thread (:mod:`bench.campaign.cell` starts it as
``python -m bench.campaign.host FD PARENT_PID``: a fresh interpreter, never a fork of the worker,
whose zenoh, rerun and Dask threads would not survive a fork). The host reads requests from the
connection on ``FD`` and runs each in its main thread through the runner of ``bench run``
(:func:`bench.run.runner.run_scenario`: the in-process switchboard on ``virtual``, the rig and the
controller as their own processes on zenoh), its output going to the cell's own log. It runs in
a session of its own, so that the worker stops a cell, its node processes with it, by process
group; it ends its group when its parent dies (it polls), so a killed worker leaves no run behind.

A request is a dict with ``kind``:

- ``run``: one cell, as ``bench run SCENARIO --controller C --bus B --mode M --seed S --out DIR
  --quiet --no-report [--no-rrd]`` would run it; the reply carries the exit code;
- ``evidence``: rebuild a finished run's ``run.rrd`` from its ``can.log`` (``bench record``) and
  write its ``report.html`` (``bench report``).

Every reply carries the host's resident memory, by which the worker replaces a host that grows,
and the request's wall and CPU time.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import resource
import signal
import sys
import threading
import time
import traceback
from collections.abc import Iterator, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

PARENT_POLL_S = 0.2
#: modules a host imports before it says it is ready (what every cell needs)
PRELOAD = (
    "bench.run.runner",
    "bench.scenario.load",
    "bench.record.provenance",
    "controller.cli",
    "controller.node",
    "rig_emulator.cli",
    "rig_emulator.node",
    "numpy.random",
)


def identity() -> dict[str, str]:
    """The package version and DBC hash this process runs with."""
    from bench.record.provenance import DBC_PATH, file_sha256, package_version

    return {"version": package_version(), "dbc_sha256": file_sha256(DBC_PATH)}


def _watch_parent(parent_pid: int) -> None:
    """End this host's process group (its node processes too) once its parent is gone."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        with contextlib.suppress(OSError):
            os.killpg(os.getpgid(0), signal.SIGKILL)
        os._exit(3)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def rss_bytes() -> int:
    """This process's resident memory now."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, ValueError, IndexError):
        return 0
    return pages * os.sysconf("SC_PAGE_SIZE")


@contextlib.contextmanager
def _output_to(log_path: str) -> Iterator[None]:
    """fd 1 and 2 (prints, logging, a native crash's last words) into ``log_path``."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        yield
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for f in (fd, *saved):
            os.close(f)


@contextlib.contextmanager
def _user_code(paths: Sequence[str]) -> Iterator[None]:
    """The cell's shipped modules importable here and in its node processes; forgotten after."""
    before = set(sys.modules)
    old_path, old_env = list(sys.path), os.environ.get("PYTHONPATH")
    if paths:
        sys.path[:0] = list(paths)
        os.environ["PYTHONPATH"] = os.pathsep.join([*paths, *([old_env] if old_env else [])])
        importlib.invalidate_caches()
    try:
        yield
    finally:
        sys.path[:] = old_path
        if old_env is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old_env
        for name in set(sys.modules) - before:  # a module the cell loaded from its own files
            module = sys.modules.get(name)
            origin = str(getattr(module, "__file__", "") or "")
            if paths and any(origin.startswith(p) for p in paths):
                del sys.modules[name]


def run_request(req: dict[str, Any]) -> int:
    """One cell, as ``bench run`` runs it: the exit code (0 pass, 1 fail, 2 config, 3 error)."""
    from bench.run.runner import RunOptions, run_scenario
    from bench.scenario.load import load_scenario
    from protocol.errors import ConfigError, HilError

    try:
        scenario = load_scenario(req["scenario"])
        options = RunOptions(
            controller=req["controller"],
            bus=req["bus"],
            mode=req["mode"],
            out=Path(req["out"]),
            seed=int(req["seed"]),
            record_rrd=bool(req["rrd"]),
        )
        print(
            f"bench: running {scenario.name} with {options.controller} on {options.bus} "
            f"({options.mode})",
            flush=True,
        )
        result = run_scenario(scenario, options)
    except ConfigError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return 2
    except HilError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return 1
    s = result.summary
    print(f"outcome: {s['outcome']}")
    for reason in s["reasons"]:
        print(f"  - {reason}")
    print(f"folder: {result.folder}", flush=True)
    return result.exit_code


def evidence_request(req: dict[str, Any]) -> int:
    """Rebuild ``run.rrd`` (unless the run has one) and write ``report.html`` of a run folder."""
    from bench.record.rebuild import rebuild_rrd
    from bench.report.run_report import write_report_safely

    folder = Path(req["folder"])
    code = 0
    if req.get("rrd") and not (folder / "run.rrd").is_file():
        try:
            rebuild_rrd(folder)
        except Exception as err:  # the report still gets written
            print(f"bench record: {type(err).__name__}: {err}", file=sys.stderr)
            code = 3
    if req.get("report") and write_report_safely(folder) is None:
        code = 3
    return code


def cpu_s() -> float:
    """CPU time of this host and of the processes it waited for (a zenoh cell's nodes)."""
    usage = (resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    return sum(u.ru_utime + u.ru_stime for u in usage)


def handle(req: dict[str, Any]) -> dict[str, Any]:
    argv = list(sys.argv)
    started, cpu = time.perf_counter(), cpu_s()
    with _output_to(req["log"]), _user_code(req.get("paths", ())):
        sys.argv = list(req.get("argv") or argv)
        try:
            code = run_request(req) if req["kind"] == "run" else evidence_request(req)
        except Exception:  # a bug of the bench, as bench run shows it: the traceback, exit 3
            traceback.print_exc()
            code = 3
        finally:
            sys.argv = argv
    return {
        "exit_code": code,
        "rss_bytes": rss_bytes(),
        "wall_s": time.perf_counter() - started,
        "cpu_s": cpu_s() - cpu,
    }


def main(argv: Sequence[str]) -> int:
    import logging

    fd, parent = int(argv[0]), int(argv[1])
    conn = Connection(fd)
    _watch_parent(parent)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    started = time.perf_counter()
    for name in PRELOAD:
        importlib.import_module(name)
    logging.basicConfig(
        level="WARNING", stream=sys.stderr, format="%(name)s %(levelname)s %(message)s"
    )
    conn.send(
        {"ready": True, "pid": os.getpid(), "import_s": time.perf_counter() - started, **identity()}
    )
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return 0
        except KeyboardInterrupt:  # a stop that came after its cell had ended
            continue
        try:
            reply = handle(req)
        except KeyboardInterrupt:
            reply = {"exit_code": 3, "rss_bytes": rss_bytes(), "wall_s": None}
        conn.send(reply)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
