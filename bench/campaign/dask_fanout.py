"""Fanning campaign cells out on Dask: the cluster, the submission, the progress, the rows.

Without a scheduler address a ``distributed.LocalCluster`` on 127.0.0.1 (no dashboard) runs one
single-threaded worker process per core; with one, the cells go to that cluster. Every cell comes
back as one row whatever happens to it: a worker that dies mid-cell has its cell re-run by Dask
elsewhere (and counted in ``attempts``), a cell whose workers keep dying, that was cancelled, or
whose task raised is an ``error`` row with the reason.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator, Sequence
from concurrent.futures import CancelledError
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from bench.campaign.cell import EVENT_TOPIC, CellOutput, run_cell
from bench.campaign.cells import CellSpec
from bench.campaign.results import NOT_RUN, Row, error_row, make_row, write_cell_folder
from protocol.errors import ClusterUnavailableError

CONNECT_TIMEOUT_S = 30.0
#: default of ``--worker-wait-s``: pending cells and no worker for this long, the rest cannot run
WORKER_WAIT_S = 120.0
WORKER_WAIT_MAX_S = 86400.0
POLL_S = 0.5


def cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@contextmanager
def dask_client(
    scheduler: str | None, workers: int | None, worker_wait_s: float = WORKER_WAIT_S
) -> Iterator[Any]:
    """A Dask client: on a new loopback ``LocalCluster``, or on the cluster at ``scheduler``
    (which must have ``workers`` connected within ``worker_wait_s``)."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is None:
        with (
            dask.config.set({"distributed.scheduler.allowed-failures": 2}),
            LocalCluster(
                n_workers=workers or cores(),
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                memory_limit=0,
                silence_logs=logging.ERROR,
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client
        return
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as err:
        raise ClusterUnavailableError(
            f"cannot reach the Dask scheduler at {scheduler} within {CONNECT_TIMEOUT_S:g} s: {err}"
        ) from err
    with client:
        try:
            client.wait_for_workers(workers or 1, timeout=worker_wait_s)
        except TimeoutError as err:
            raise ClusterUnavailableError(
                f"the Dask cluster at {scheduler} has fewer than "
                f"{workers or 1} worker(s) after {worker_wait_s:g} s (--worker-wait-s)"
            ) from err
        yield client


class Progress:
    """Cells done, passed, failed, could not run and running: a tqdm bar on a terminal, else
    one line per finished cell (CI logs)."""

    def __init__(self, total: int, done: Sequence[Row], name: str, enabled: bool) -> None:
        from tqdm import tqdm

        self.counts = Counter(str(r["outcome"]) for r in done)
        self.total, self.finished = total, len(done)
        self.lines = enabled and not sys.stderr.isatty()
        self.bar = tqdm(
            total=total,
            initial=len(done),
            desc=name,
            unit="cell",
            file=sys.stderr,
            disable=not enabled or self.lines,
            dynamic_ncols=True,
        )
        self.running = 0
        self._show()

    def _show(self) -> None:
        self.bar.set_postfix_str(
            f"passed {self.counts['pass']}, failed {self.counts['fail']}, could not run "
            f"{sum(self.counts[o] for o in NOT_RUN)}, running {self.running}",
            refresh=True,
        )

    def done(self, row: Row) -> None:
        self.counts[str(row["outcome"])] += 1
        self.finished += 1
        self.bar.update(1)
        reasons = f": {row['reasons']}" if row["outcome"] != "pass" and row.get("reasons") else ""
        if self.lines:
            wall = f" in {row['wall_s']:.1f} s" if row.get("wall_s") is not None else ""
            print(
                f"[{self.finished}/{self.total}] {row['cell']}: {row['outcome']}{wall}{reasons}",
                file=sys.stderr,
                flush=True,
            )
        elif reasons:
            self.bar.write(f"  {row['cell']}: {row['outcome']}{reasons}", file=sys.stderr)
        self._show()

    def set_running(self, n: int) -> None:
        if n != self.running:
            self.running = n
            self._show()

    def close(self) -> None:
        self.bar.close()


def _handle(result: Any, spec: CellSpec, out: Path) -> Row:
    """The row of a finished future: ``result`` is what ``as_completed(with_results=True)``
    gives (the cell's output, a ``(type, exception, traceback)`` triple, or a CancelledError)."""
    from distributed import KilledWorker

    if isinstance(result, CellOutput):
        row = make_row(spec, result, attempts=None)
        write_cell_folder(out, spec, row, result)
        return row
    err = result[1] if isinstance(result, tuple) and len(result) == 3 else result
    if isinstance(err, KilledWorker):
        reason = f"could not run: the Dask workers given this cell kept dying ({err})"
    elif isinstance(err, CancelledError):
        reason = "not run: the cell was cancelled"
    elif isinstance(err, BaseException):
        reason = f"could not run: the cell raised {type(err).__name__}: {err}"
    else:
        reason = f"could not run: the worker returned {type(result).__name__}, not a result"
    row = error_row(spec, reason)
    write_cell_folder(out, spec, row, None, note=reason)
    return row


def _threads(client: Any) -> int:
    """Worker threads connected now (0: no worker)."""
    return sum(client.nthreads().values())


def collect(
    client: Any,
    todo: Sequence[CellSpec],
    out: Path,
    bar: Progress,
    worker_wait_s: float = WORKER_WAIT_S,
) -> dict[str, Row]:
    """Run ``todo``, unpack each cell's folder as it comes back; a row per cell, whatever happens.

    A liveness guard only: pending cells with no worker connected for ``worker_wait_s`` are
    ``error`` rows saying so.

    At most one cell per connected worker thread is submitted at a time: Dask counts a worker's
    death against every task assigned to it, queued ones too, so a cell that kills its worker
    must not take the cells queued behind it down with it.
    """
    from distributed import as_completed, wait

    starts: Counter[str] = Counter()  # Dask key -> times a worker started it (pushed events)
    lock = threading.Lock()

    def on_event(event: tuple[float, Any]) -> None:
        msg = event[1]
        if isinstance(msg, dict) and msg.get("event") == "start":
            with lock:
                starts[str(msg.get("key"))] += 1

    client.subscribe_topic(EVENT_TOPIC, on_event)
    waiting = list(todo)
    in_flight: dict[str, tuple[Any, CellSpec]] = {}
    keys: dict[str, str] = {}
    # with results: the client fetches each output as soon as it is done, so a worker that dies
    # later cannot take a finished cell with it (Dask recomputes data lost before that)
    pending = as_completed([], with_results=True)
    rows: dict[str, Row] = {}
    last_worker = time.monotonic()
    try:
        while waiting or in_flight:
            threads = _threads(client)
            while waiting and len(in_flight) < max(1, threads):
                spec = waiting.pop(0)
                key = f"bench-cell-{spec.cell_id}-{uuid.uuid4().hex[:8]}"
                future = client.submit(run_cell, spec, pure=False, key=key)
                in_flight[future.key] = (future, spec)
                pending.add(future)
            batch = pending.next_batch(block=False)
            for future, result in batch:
                _, spec = in_flight.pop(future.key)
                rows[spec.cell_id] = row = _handle(result, spec, out)
                keys[spec.cell_id] = future.key
                future.release()
                bar.done(row)
            if batch:
                continue
            if not in_flight:  # no worker to give a cell to
                time.sleep(POLL_S)
            with contextlib.suppress(TimeoutError):  # returns as soon as one cell is done
                wait(
                    [f for f, _ in in_flight.values()],
                    timeout=POLL_S,
                    return_when="FIRST_COMPLETED",
                )
            time.sleep(0.02)  # as_completed hands the done cell over from its own thread
            with lock:
                bar.set_running(sum(starts[key] > 0 for key in in_flight))
            if threads:
                last_worker = time.monotonic()
            elif time.monotonic() - last_worker > worker_wait_s:
                reason = (
                    f"could not run: no Dask worker was connected for {worker_wait_s:g} s "
                    "(--worker-wait-s)"
                )
                _give_up(in_flight, waiting, rows, out, bar, reason)
    except KeyboardInterrupt:
        _give_up(in_flight, waiting, rows, out, bar, "not run: the campaign was interrupted")
    _count_attempts(client, rows, keys, starts)
    return rows


def _give_up(
    in_flight: dict[str, tuple[Any, CellSpec]],
    waiting: list[CellSpec],
    rows: dict[str, Row],
    out: Path,
    bar: Progress,
    reason: str,
) -> None:
    for future, _ in in_flight.values():
        future.cancel()
    for spec in [spec for _, spec in in_flight.values()] + waiting:
        rows[spec.cell_id] = row = error_row(spec, reason)
        write_cell_folder(out, spec, row, None, note=reason)
        bar.done(row)
    in_flight.clear()
    waiting.clear()


def _count_attempts(
    client: Any, rows: dict[str, Row], keys: dict[str, str], starts: Counter[str]
) -> None:
    """How many times a worker started each cell (more than 1: a worker died running it)."""
    logged: Counter[str] = Counter()
    with contextlib.suppress(Exception):  # the pushed counts stand if the log is unavailable
        for _, msg in client.get_events(EVENT_TOPIC):
            if isinstance(msg, dict) and msg.get("event") == "start":
                logged[str(msg.get("key"))] += 1
    with contextlib.suppress(Exception):
        client.unsubscribe_topic(EVENT_TOPIC)
    for cell_id, key in keys.items():
        attempts = max(starts[key], logged[key])
        if attempts:
            rows[cell_id]["attempts"] = attempts
