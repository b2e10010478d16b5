"""Fanning campaign cells out on Dask: the cluster, the submission, the progress, the rows.

Without a scheduler address a ``distributed.LocalCluster`` on 127.0.0.1 runs one single-threaded
worker process per core; its scheduler, nannies and workers speak TLS with certificates made for
this campaign (``Security.temporary()``: held in memory, so only this campaign's processes can
connect) and serve no HTTP unless ``--dashboard`` (then the scheduler's, on 127.0.0.1). With an
address the cells go to that cluster: ``tls://`` with the given or configured certificates,
``tcp://`` with a warning that whoever reaches it can run code. Dask's own log lines go to
``dask.log`` in the campaign folder. Every cell comes back as one row whatever happens to it: a
worker that dies mid-cell has its cell re-run by Dask elsewhere (and counted in ``attempts``), a
cell whose workers keep dying, that was cancelled, or whose task raised is an ``error`` row with
the reason.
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
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from bench.campaign import forkserver
from bench.campaign.cell import (
    EVENT_TOPIC,
    CellOutput,
    EvidenceOutput,
    rebuild_evidence,
    run_cell,
    warm_up,
    worker_identity,
)
from bench.campaign.cells import CellSpec
from bench.campaign.options import WORKER_WAIT_S, CampaignOptions
from bench.campaign.phases import Phases
from bench.campaign.results import NOT_RUN, Row, error_row, make_row, write_cell_folder
from protocol.errors import ClusterUnavailableError, ConfigError

CONNECT_TIMEOUT_S = 30.0
POLL_S = 0.5
HANDOVER_S = 0.05  # a finished cell's output reaches as_completed from its thread within this
DASK_LOG = "dask.log"
#: the LocalCluster's configuration (its workers get it from their nannies): two more tries of a
#: cell whose worker died, and less of the sampling a cell does not need: no profiler in the
#: workers (a stack sample of the running cell every 10 ms), the system monitor every 5 s
#: instead of 0.5 s, the event loops' liveness tick every 0.5 s instead of 20 ms (together a
#: third of a worker's CPU time beside its cells)
LOCAL_CONFIG = {
    "distributed.scheduler.allowed-failures": 2,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "500ms",
}
TCP_WARNING = (
    "bench: warning: {address} is a tcp:// scheduler: whoever reaches it can run code as its "
    "workers' users; use tls:// (docs/campaigns.md)"
)


def cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


class CampaignWorker(WorkerPlugin):
    """A worker plugin, set up as the worker starts (a LocalCluster's, before it registers) or
    joins the campaign (a cluster's): no HTTP server on the worker (``dask worker`` always
    starts one), its log lines into the campaign's log file when it is on this machine, and its
    first warm cell host starting at once, so that its imports overlap the cluster's start."""

    name = "bench-campaign-worker"

    def __init__(self, log_path: str | None) -> None:
        self.log_path = log_path

    def setup(self, worker: Any) -> None:
        server = getattr(worker, "http_server", None)
        if server is not None:
            with contextlib.suppress(Exception):
                server.stop()
        if self.log_path:
            _log_to_file(self.log_path)
        warm_up(1)

    def teardown(self, worker: Any) -> None:
        pass


def _stop_http(dask_scheduler: Any) -> None:
    """No HTTP server on the scheduler (Dask starts one whatever the dashboard option)."""
    server = getattr(dask_scheduler, "http_server", None)
    if server is not None:
        server.stop()


def _log_to_file(path: str) -> None:
    """Dask's loggers into ``path`` instead of the terminal."""
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(
        logging.Formatter("%(asctime)s %(process)d %(name)s %(levelname)s %(message)s")
    )
    for name in ("distributed", "dask"):
        logger = logging.getLogger(name)
        for old in list(logger.handlers):
            if isinstance(old, logging.StreamHandler) and not isinstance(old, logging.FileHandler):
                logger.removeHandler(old)
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        logger.propagate = False


def tls_security(options: CampaignOptions) -> Any:
    """The client's TLS settings for ``--scheduler tls://``: the options, else Dask's config;
    ConfigError in one line when neither names a CA and a certificate."""
    import dask
    from distributed.security import Security

    ca = options.tls_ca_file or dask.config.get("distributed.comm.tls.ca-file", None)
    cert = options.tls_cert or dask.config.get("distributed.comm.tls.client.cert", None)
    key = options.tls_key or dask.config.get("distributed.comm.tls.client.key", None)
    missing = [flag for flag, v in (("--tls-ca-file", ca), ("--tls-cert", cert)) if not v]
    if missing:
        raise ConfigError(
            f"--scheduler {options.scheduler}: a tls:// scheduler needs {' and '.join(missing)} "
            "(or distributed.comm.tls.ca-file / .client.cert in Dask's config)"
        )
    try:
        return Security(
            tls_ca_file=str(ca),
            tls_client_cert=str(cert),
            tls_client_key=str(key) if key else None,
            require_encryption=True,
        )
    except (OSError, ValueError, TypeError) as err:
        raise ConfigError(f"--scheduler {options.scheduler}: TLS files: {err}") from err


def check_workers(client: Any, expect: dict[str, str]) -> None:
    """Every worker runs the client's package version and DBC; ConfigError naming the first
    that does not."""
    try:
        found = client.run(worker_identity)
    except Exception as err:  # a worker without the package cannot even answer
        raise ConfigError(
            f"a Dask worker cannot run the bench: {type(err).__name__}: {err}"
        ) from err
    for address, have in sorted(found.items()):
        for key, what in (("version", "shield-hil"), ("dbc_sha256", "DBC sha256")):
            if have.get(key) != expect.get(key):
                raise ConfigError(
                    f"the Dask worker {address} has {what} {have.get(key)}, this client "
                    f"{expect.get(key)}: install the client's version on every worker"
                )


class Cluster:
    """A Dask client: on a new loopback ``LocalCluster`` (TLS, no HTTP), or on the cluster at
    ``--scheduler`` (which must have ``--workers`` connected within ``--worker-wait-s``); every
    worker checked against ``expect`` and warming up its cell hosts. :meth:`close` ends it (a
    LocalCluster's workers and their hosts with it); :meth:`close_in_background` lets the
    client write its tables meanwhile."""

    def __init__(self, options: CampaignOptions, out: Path, expect: dict[str, str]) -> None:
        self._stack = contextlib.ExitStack()
        try:
            self.client = self._start(options, out, expect)
        except BaseException:
            self._stack.close()
            raise
        self._closer: threading.Thread | None = None

    def _start(self, options: CampaignOptions, out: Path, expect: dict[str, str]) -> Any:
        import warnings

        import dask
        from distributed import Client, LocalCluster
        from distributed.security import Security

        stack = self._stack
        log_path = out / DASK_LOG
        _log_to_file(str(log_path))
        stack.enter_context(warnings.catch_warnings())
        warnings.simplefilter("ignore")  # Dask's port and version notes: in dask.log instead
        logging.captureWarnings(True)
        stack.callback(logging.captureWarnings, False)
        if options.scheduler is None:
            security = Security.temporary()
            stack.enter_context(dask.config.set(LOCAL_CONFIG))
            if forkserver.started():  # the workers are forks of one process that imported Dask
                method = {"distributed.worker.multiprocessing-method": "forkserver"}
                stack.enter_context(dask.config.set(method))
                forkserver.configure()
            cluster = LocalCluster(
                n_workers=options.workers or cores(),
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                protocol="tls",
                security=security,
                dashboard_address="127.0.0.1:0",
                scheduler_kwargs={"dashboard": options.dashboard},
                memory_limit=0,
                silence_logs=logging.ERROR,
                # set up in each worker process before it registers (and again in a worker
                # its nanny restarts): its warm host starts while the cluster comes up
                plugins={CampaignWorker(str(log_path))},
            )
            stack.callback(cluster.close)
            client = Client(cluster, security=security)
            stack.callback(client.close)
            if not options.dashboard:  # on the scheduler's own event loop
                client.run_on_scheduler(_stop_http)
        else:
            security = None
            if options.scheduler.startswith("tls://"):
                security = tls_security(options)
            else:
                print(TCP_WARNING.format(address=options.scheduler), file=sys.stderr, flush=True)
            try:
                client = Client(
                    options.scheduler,
                    timeout=CONNECT_TIMEOUT_S,
                    security=security,
                )
            except (OSError, TimeoutError) as err:
                raise ClusterUnavailableError(
                    f"cannot reach the Dask scheduler at {options.scheduler} within "
                    f"{CONNECT_TIMEOUT_S:g} s: {err}"
                ) from err
            stack.callback(client.close)
            try:
                client.wait_for_workers(options.workers or 1, timeout=options.worker_wait_s)
            except TimeoutError as err:
                raise ClusterUnavailableError(
                    f"the Dask cluster at {options.scheduler} has fewer than "
                    f"{options.workers or 1} worker(s) after {options.worker_wait_s:g} s "
                    "(--worker-wait-s)"
                ) from err
            client.register_plugin(CampaignWorker(None))  # also on workers that join later
        check_workers(client, expect)
        with log_path.open("a", encoding="utf-8") as log:  # where the cluster is, for its users
            address = getattr(client.scheduler, "address", None)
            log.write(f"bench campaign: scheduler at {address}\n")
        return client

    def close_in_background(self) -> None:
        """Start closing (:meth:`close` waits for it)."""
        if self._closer is None:
            self._closer = threading.Thread(
                target=self._stack.close, name="bench-cluster-close", daemon=True
            )
            self._closer.start()

    def close(self) -> None:
        """Close the client and, a LocalCluster, its workers; return once they are gone."""
        if self._closer is None:
            self._stack.close()
        else:
            self._closer.join()


@contextmanager
def dask_client(options: CampaignOptions, out: Path, expect: dict[str, str]) -> Iterator[Any]:
    """A :class:`Cluster`'s client for a ``with`` block."""
    cluster = Cluster(options, out, expect)
    try:
        yield cluster.client
    finally:
        cluster.close()


class Progress:
    """Cells done, passed, failed, could not run and running: a tqdm bar on a terminal, else
    one line per finished cell (CI logs)."""

    def __init__(self, total: int, done: Sequence[Row], name: str, enabled: bool) -> None:
        from tqdm import tqdm

        self.counts = Counter(str(r["outcome"]) for r in done)
        self.total, self.finished = total, len(done)
        self.enabled = enabled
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
        elif reasons and self.enabled:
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


def _drain(pending: Any, within_s: float) -> list[Any]:
    """What ``pending`` (an ``as_completed``) has ready, polled for at most ``within_s``."""
    deadline = time.monotonic() + within_s
    while True:
        batch: list[Any] = pending.next_batch(block=False)
        if batch or time.monotonic() >= deadline:
            return batch
        time.sleep(0.002)


def _same(data: bytes) -> bytes:
    return data


def _threads(client: Any) -> int:
    """Worker threads connected now (0: no worker)."""
    return sum(client.nthreads().values())


def collect(
    client: Any,
    todo: Sequence[CellSpec],
    out: Path,
    bar: Progress,
    worker_wait_s: float = WORKER_WAIT_S,
    bundle: bytes | None = None,
    phases: Phases | None = None,
    last_submitted: Callable[[], None] | None = None,
) -> dict[str, Row]:
    """Run ``todo``, unpack each cell's folder as it comes back; a row per cell, whatever happens.

    A liveness guard only: pending cells with no worker connected for ``worker_wait_s`` are
    ``error`` rows saying so. ``last_submitted`` is called once the last cell is submitted (the
    client has time on its hands until the end).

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
                if phases is not None and not starts:
                    phases.at_epoch("first_cell_started_s", float(event[0]))
                starts[str(msg.get("key"))] += 1

    client.subscribe_topic(EVENT_TOPIC, on_event)
    # the cells' shipped modules: a task of their own, not scattered data, so that Dask makes
    # them again when the worker holding them dies; each worker fetches them once
    shipped = (
        client.submit(_same, bundle, key=f"bench-bundle-{uuid.uuid4().hex}", pure=False)
        if bundle
        else None
    )
    waiting = list(todo)
    in_flight: dict[str, tuple[Any, CellSpec]] = {}
    keys: dict[str, str] = {}
    # with results: the client fetches each output as soon as it is done, so a worker that dies
    # later cannot take a finished cell with it (Dask recomputes data lost before that)
    pending = as_completed([], with_results=True, loop=client.loop)
    rows: dict[str, Row] = {}
    last_worker = time.monotonic()

    def submit(threads: int) -> None:
        while waiting and len(in_flight) < max(1, threads):
            spec = waiting.pop(0)
            key = f"bench-cell-{spec.cell_id}-{uuid.uuid4().hex[:8]}"
            future = client.submit(run_cell, spec, shipped, pure=False, key=key)
            in_flight[future.key] = (future, spec)
            pending.add(future)
            if not waiting and last_submitted is not None:
                last_submitted()

    done: list[tuple[CellSpec, Any]] = []  # fetched, not yet unpacked
    threads, counted = _threads(client), time.monotonic()
    try:
        while waiting or in_flight:
            if time.monotonic() - counted >= POLL_S:  # a round trip to the scheduler
                threads, counted = _threads(client), time.monotonic()
            submit(threads)
            batch = pending.next_batch(block=False)
            if not batch:
                if not in_flight:  # no worker to give a cell to
                    time.sleep(POLL_S)
                # returns as soon as one cell is done (a cancelled one too: as_completed
                # reports it, from its own thread, once it has fetched the output)
                with contextlib.suppress(TimeoutError, CancelledError):
                    wait(
                        [f for f, _ in in_flight.values()],
                        timeout=POLL_S,
                        return_when="FIRST_COMPLETED",
                    )
                batch = _drain(pending, HANDOVER_S if in_flight else 0.0)
            for future, result in batch:
                _, spec = in_flight.pop(future.key)
                keys[spec.cell_id] = future.key
                future.release()
                done.append((spec, result))
            submit(threads)  # the threads these cells freed get the next ones at once
            while done:  # then their folders are unpacked, meanwhile
                spec, result = done[0]
                rows[spec.cell_id] = row = _handle(result, spec, out)
                done.pop(0)
                if phases is not None and len(rows) == 1:
                    phases.mark("first_row_s")
                bar.done(row)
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
        for spec, result in done:  # finished before the interrupt: their outputs stand
            if spec.cell_id not in rows:
                rows[spec.cell_id] = row = _handle(result, spec, out)
                bar.done(row)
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


def rebuild(
    client: Any, jobs: Sequence[tuple[str, Path, bool]], timeout_s: float
) -> dict[str, str]:
    """The evidence of finished cells, on the workers in parallel: ``(cell, run folder, rrd?)``
    each gets ``run.rrd`` rebuilt from its ``can.log`` (when asked) and its ``report.html``;
    the files come back into the folder. The cells whose evidence could not be made, and why."""
    import io
    import zipfile

    from distributed import as_completed

    from bench.campaign.cell import zip_folder

    futures: dict[str, tuple[str, Path]] = {}
    submitted = []
    for cell_id, folder, rrd in jobs:
        data = zip_folder(folder, skip=("run.rrd",))
        key = f"bench-evidence-{cell_id}-{uuid.uuid4().hex[:8]}"
        future = client.submit(
            rebuild_evidence, cell_id, data, rrd, True, timeout_s, pure=False, key=key
        )
        futures[future.key] = (cell_id, folder)
        submitted.append(future)
    problems: dict[str, str] = {}
    for future, result in as_completed(
        submitted, with_results=True, raise_errors=False, loop=client.loop
    ):
        cell_id, folder = futures[future.key]
        if not isinstance(result, EvidenceOutput):
            problems[cell_id] = f"the worker could not rebuild it: {result!r}"[:300]
            continue
        with zipfile.ZipFile(io.BytesIO(result.files_zip)) as zf:
            zf.extractall(folder)
        if result.exit_code != 0:
            lines = result.log_tail.strip().splitlines()
            problems[cell_id] = lines[-1] if lines else f"exit code {result.exit_code}"
    return problems
