"""``bench campaign``: a run matrix fanned out on Dask, collected into one table and report.

Without ``--scheduler`` a ``distributed.LocalCluster`` on 127.0.0.1 (no dashboard) runs one
single-threaded worker process per core; with ``--scheduler tcp://HOST:PORT`` the cells go to an
existing cluster. Each cell is one ordinary ``bench run`` subprocess on a worker
(:mod:`bench.campaign_cell`), whose run folder comes back as zip bytes and lands in
``DIR/runs/<cell>/``. A worker that dies mid-cell has its cell re-run elsewhere by Dask; a cell
whose worker keeps dying, that hangs past its timeout, or whose run errors is one row with its
outcome. Exit code: 0 every cell passed, 1 some failed, 3 some could not run.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import os
import re
import shutil
import sys
import threading
import time
import uuid
import zipfile
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from bench.campaign_cell import EVENT_TOPIC, LOG_NAME, CellOutput, read_json, run_cell
from bench.campaign_cells import CellSpec, expand
from bench.campaign_file import Campaign, load_campaign
from bench.campaign_results import (
    NOT_RUN,
    Row,
    error_row,
    exit_code,
    make_row,
    write_junit,
    write_tables,
)
from protocol.errors import ConfigError, HilError

EXIT_UNAVAILABLE = 3
CONNECT_TIMEOUT_S = 30.0
NO_WORKER_S = 120.0  # pending cells and no worker for this long: the rest cannot run
POLL_S = 0.5
CELL_FILE = "cell.json"
_ADDRESS = re.compile(r"(tcp|tls)://[^\s/:]+:\d{1,5}")


@dataclass(frozen=True)
class CampaignOptions:
    """The ``bench campaign`` options."""

    out: Path
    scheduler: str | None = None
    workers: int | None = None
    cell_timeout_s: float | None = None
    resume: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        if self.scheduler is not None and not _ADDRESS.fullmatch(self.scheduler):
            raise ConfigError(f"--scheduler {self.scheduler!r}: expected tcp://HOST:PORT")
        if self.workers is not None and not 1 <= self.workers <= 1024:
            raise ConfigError(f"--workers {self.workers}: valid: 1 to 1024")
        if self.cell_timeout_s is not None and not 0 < self.cell_timeout_s < 1e7:
            raise ConfigError(f"--cell-timeout-s {self.cell_timeout_s}: must be > 0")


class ClusterUnavailableError(HilError):
    """The Dask cluster cannot be reached or has no worker: nothing could run."""


def cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A Dask client: on a new loopback ``LocalCluster``, or on the cluster at ``scheduler``."""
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
            client.wait_for_workers(workers or 1, timeout=NO_WORKER_S)
        except TimeoutError as err:
            raise ClusterUnavailableError(
                f"the Dask cluster at {scheduler} has fewer than "
                f"{workers or 1} worker(s) after {NO_WORKER_S:g} s"
            ) from err
        yield client


# -- run folders ------------------------------------------------------------------------------


def _write_cell_folder(
    out: Path, spec: CellSpec, row: Row, output: CellOutput | None, note: str = ""
) -> None:
    """Unpack a cell's returned run folder into ``out/runs/<cell>`` (atomically replaced)."""
    runs = out / "runs"
    part = runs / f".{spec.cell_id}.part-{uuid.uuid4().hex[:8]}"
    part.mkdir(parents=True)
    if output is not None:
        with zipfile.ZipFile(io.BytesIO(output.folder_zip)) as zf:
            zf.extractall(part)
    if note:
        (part / LOG_NAME).write_text(note + "\n", encoding="utf-8")
    (part / CELL_FILE).write_text(
        json.dumps(
            {
                "cell": spec.cell_id,
                "fingerprint": spec.fingerprint,
                "row": row,
                "pid": None if output is None else output.pid,
            },
            indent=2,
            default=str,
        )
        + "\n"
    )
    final = runs / spec.cell_id
    if final.exists():
        shutil.rmtree(final)
    part.rename(final)


def completed_row(out: Path, spec: CellSpec) -> Row | None:
    """The row of a cell whose run folder is complete: the same cell, judged pass or fail."""
    folder = out / "runs" / spec.cell_id
    record = read_json(folder / CELL_FILE)
    if record is None or record.get("fingerprint") != spec.fingerprint:
        return None
    row = record.get("row")
    if not isinstance(row, dict) or row.get("outcome") not in ("pass", "fail"):
        return None
    return row if (folder / "summary.json").is_file() else None


# -- collecting -------------------------------------------------------------------------------


class _Progress:
    """Cells done, passed, failed, could not run and running: a tqdm bar on a terminal, else
    one line per finished cell (CI logs)."""

    def __init__(self, total: int, done: Sequence[Row], name: str, enabled: bool) -> None:
        from tqdm import tqdm  # type: ignore[import-untyped]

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


def _handle(future: Any, spec: CellSpec, out: Path) -> Row:
    from distributed import KilledWorker

    if future.status == "finished":
        output: CellOutput = future.result()
        row = make_row(spec, output, attempts=None)
        _write_cell_folder(out, spec, row, output)
        return row
    if future.status == "cancelled":
        reason = "not run: the cell was cancelled"
    else:
        err = future.exception()
        if isinstance(err, KilledWorker):
            reason = (
                f"could not run: every Dask worker that ran this cell died "
                f"({type(err).__name__}: {err})"
            )
        else:
            reason = f"could not run: the cell raised {type(err).__name__}: {err}"
    row = error_row(spec, reason)
    _write_cell_folder(out, spec, row, None, note=reason)
    return row


def _collect(client: Any, todo: Sequence[CellSpec], out: Path, bar: _Progress) -> dict[str, Row]:
    """Submit ``todo``, wait for every cell, unpack its folder; a row per cell, whatever happens."""
    from distributed import as_completed

    starts: Counter[str] = Counter()  # Dask key -> times a worker started it (pushed events)
    lock = threading.Lock()

    def on_event(event: tuple[float, Any]) -> None:
        msg = event[1]
        if isinstance(msg, dict) and msg.get("event") == "start":
            with lock:
                starts[str(msg.get("key"))] += 1

    client.subscribe_topic(EVENT_TOPIC, on_event)
    specs, keys = {}, {}
    for spec in todo:
        future = client.submit(
            run_cell, spec, pure=False, key=f"bench-cell-{spec.cell_id}-{uuid.uuid4().hex[:8]}"
        )
        specs[future.key] = (future, spec)
    pending = as_completed([f for f, _ in specs.values()])
    rows: dict[str, Row] = {}
    last_worker = time.monotonic()
    try:
        while not pending.is_empty():
            batch = pending.next_batch(block=False)
            for future in batch:
                _, spec = specs.pop(future.key)
                rows[spec.cell_id] = row = _handle(future, spec, out)
                keys[spec.cell_id] = future.key
                future.release()
                bar.done(row)
            if batch:
                continue
            time.sleep(POLL_S)
            with lock:
                bar.set_running(sum(starts[key] > 0 for key in specs))
            if client.nthreads():
                last_worker = time.monotonic()
            elif time.monotonic() - last_worker > NO_WORKER_S:
                reason = f"could not run: no Dask worker was connected for {NO_WORKER_S:g} s"
                _give_up(specs, rows, out, bar, reason)
                break
    except KeyboardInterrupt:
        _give_up(specs, rows, out, bar, "not run: the campaign was interrupted")
    _count_attempts(client, rows, keys, starts)
    return rows


def _give_up(
    specs: dict[str, tuple[Any, CellSpec]],
    rows: dict[str, Row],
    out: Path,
    bar: _Progress,
    reason: str,
) -> None:
    for future, spec in specs.values():
        future.cancel()
        rows[spec.cell_id] = row = error_row(spec, reason)
        _write_cell_folder(out, spec, row, None, note=reason)
        bar.done(row)
    specs.clear()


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


def run_campaign(
    campaign: Campaign, cells: Sequence[CellSpec], options: CampaignOptions
) -> tuple[list[Row], int, dict[str, Any]]:
    """Run every cell not already complete (with ``resume``); write the results; exit code."""
    from bench.campaign_report import write_report

    out = options.out
    out.mkdir(parents=True, exist_ok=True)
    if Path(campaign.source).is_file():
        shutil.copyfile(campaign.source, out / "campaign.toml")
    resumed = {
        c.cell_id: row
        for c in cells
        if options.resume and (row := completed_row(out, c)) is not None
    }
    todo = [c for c in cells if c.cell_id not in resumed]
    bar = _Progress(len(cells), list(resumed.values()), campaign.name, options.progress)
    started = time.perf_counter()
    try:
        if todo:
            with dask_client(options.scheduler, options.workers) as client:
                fresh = _collect(client, todo, out, bar)
                for spec in todo:  # attempts are known only now: keep them in cell.json too
                    _update_record(out, spec, fresh[spec.cell_id])
        else:
            fresh = {}
    finally:
        bar.close()
    rows = [resumed.get(c.cell_id) or fresh[c.cell_id] for c in cells]
    write_tables(rows, out)
    write_junit(rows, out, campaign.name)
    code = exit_code(rows)
    info = {
        "name": campaign.name,
        "cells": len(cells),
        "resumed": len(resumed),
        "ran": len(todo),
        "wall_s": round(time.perf_counter() - started, 3),
        "scheduler": options.scheduler or "LocalCluster",
        "workers": options.workers or (cores() if options.scheduler is None else None),
        "outcomes": dict(Counter(str(r["outcome"]) for r in rows)),
        "exit_code": code,
    }
    (out / "campaign.json").write_text(json.dumps(info, indent=2) + "\n")
    write_report(rows, out, campaign, info)
    return rows, code, info


def _update_record(out: Path, spec: CellSpec, row: Row) -> None:
    path = out / "runs" / spec.cell_id / CELL_FILE
    record = read_json(path)
    if record is not None:
        record["row"] = row
        path.write_text(json.dumps(record, indent=2, default=str) + "\n")


# -- command line -----------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="campaign TOML (see docs/campaigns.md)")
    p.add_argument("--out", type=Path, help="campaign folder (default: a new one under campaigns/)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="tcp://HOST:PORT of an existing Dask scheduler (default: a LocalCluster on 127.0.0.1)",
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="LocalCluster: worker processes (default: one per core); with "
        "--scheduler: wait for N workers before starting",
    )
    p.add_argument(
        "--cell-timeout-s",
        type=float,
        metavar="S",
        help="wall-clock limit of one cell (default: the file's cell_timeout_s)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="skip cells whose run folder in --out is complete (pass or fail)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    """``bench campaign``; ConfigError propagates (the caller prints it and exits 2)."""
    if args.resume and args.out is None:
        raise ConfigError("--resume needs --out DIR (the campaign folder to resume)")
    campaign = load_campaign(args.file)
    out = args.out or Path("campaigns") / (
        f"{datetime.now().strftime('%Y%m%d-%H%M%S')}_{campaign.name}"
    )
    options = CampaignOptions(
        out=out,
        scheduler=args.scheduler,
        workers=args.workers,
        cell_timeout_s=args.cell_timeout_s,
        resume=args.resume,
        progress=not args.quiet,
    )
    cells = expand(campaign, options.cell_timeout_s)
    where = options.scheduler or f"a LocalCluster of {options.workers or cores()} worker(s)"
    print(f"bench: campaign {campaign.name}: {len(cells)} cells on {where}", flush=True)
    try:
        rows, code, info = run_campaign(campaign, cells, options)
    except ClusterUnavailableError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    counts = Counter(str(r["outcome"]) for r in rows)
    text = ", ".join(
        f"{counts[o]} {o}" for o in ("pass", "fail", "config-error", "error") if counts[o]
    )
    resumed = info["resumed"]
    print(
        f"campaign {campaign.name}: {len(rows)} cells: {text}"
        + (f" ({resumed} complete in --out, not run again)" if resumed else "")
    )
    print(f"results: {out / 'results.parquet'} {out / 'results.csv'} {out / 'junit.xml'}")
    print(f"report: {out / 'report.html'}")
    return code
