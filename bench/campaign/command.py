"""``bench campaign``: a run matrix fanned out on Dask, collected into one table and report.

Without ``--scheduler`` a ``distributed.LocalCluster`` on 127.0.0.1 (TLS with certificates made
for the campaign, no HTTP) runs one single-threaded worker process per core; with ``--scheduler
tls://HOST:PORT`` (or ``tcp://``) the cells go to an existing cluster. Each worker runs its
cells in warm host processes (:mod:`bench.campaign.host`) through the runner of ``bench run``;
a cell's run folder comes back as zip bytes and lands in ``DIR/runs/<cell>/``. After the cells,
the failed ones (and, when something failed, the worst) get their evidence made on the workers
in parallel: ``run.rrd`` rebuilt from ``can.log`` (``rrd = "failed"``) and ``report.html``. A
worker that dies mid-cell has its cell re-run elsewhere by Dask; a cell whose worker keeps
dying, that hangs past its timeout, or whose run errors is one row with its outcome. One
campaign at a time writes a folder (a lock on ``DIR/.campaign.lock``). Exit code: 0 every cell
passed, 1 some failed, 2 bad file or options, 3 some could not run.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import importlib.util
import json
import os
import shutil
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

from bench.campaign.bundle import make_bundle
from bench.campaign.cells import CellSpec, expand
from bench.campaign.dask_fanout import (
    Cluster,
    ClusterUnavailableError,
    Progress,
    collect,
    cores,
    rebuild,
    tls_security,
)
from bench.campaign.file import Campaign, load_campaign
from bench.campaign.host import identity
from bench.campaign.options import CampaignOptions
from bench.campaign.phases import Phases, cpu_s
from bench.campaign.report import evidence_cells, write_report
from bench.campaign.results import (
    Row,
    completed_row,
    exit_code,
    import_table_writers,
    update_record,
    write_junit,
    write_tables,
)
from bench.record.folder import output_folder
from protocol.errors import ConfigError

EXIT_UNAVAILABLE = 3
LOCK_FILE = ".campaign.lock"
EVIDENCE_TIMEOUT_S = 600.0

__all__ = ["CampaignOptions", "main", "run_campaign"]


@contextlib.contextmanager
def folder_lock(out: Path) -> Iterator[None]:
    """Hold ``out/.campaign.lock`` (``flock``: a campaign that died holds nothing); ConfigError
    in one line when a live campaign holds it."""
    path = out / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            raise ConfigError(
                f"--out {out}: another campaign (pid {holder}) is writing to this folder; "
                "wait for it or give another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def _previous_info(out: Path) -> dict[str, Any] | None:
    try:
        info = json.loads((out / "campaign.json").read_text())
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def _prefetch_table_writers() -> None:
    threading.Thread(target=import_table_writers, name="bench-table-imports", daemon=True).start()


def run_campaign(
    campaign: Campaign,
    cells: Sequence[CellSpec],
    options: CampaignOptions,
    phases: Phases | None = None,
) -> tuple[list[Row], int, dict[str, Any]]:
    """Run every cell not already complete (with ``resume``); write the results; exit code."""
    out = output_folder(options.out)
    with folder_lock(out):
        return _run_locked(campaign, cells, options, out, phases or Phases())


def _run_locked(
    campaign: Campaign,
    cells: Sequence[CellSpec],
    options: CampaignOptions,
    out: Path,
    phases: Phases,
) -> tuple[list[Row], int, dict[str, Any]]:
    resumed = {
        c.cell_id: row
        for c in cells
        if options.resume and (row := completed_row(out, c)) is not None
    }
    todo = [c for c in cells if c.cell_id not in resumed]
    previous = _previous_info(out) if resumed else None
    if not todo and previous is not None and (out / "report.html").is_file():
        rows = [resumed[c.cell_id] for c in cells]  # nothing to do: what is there stands
        return rows, exit_code(rows), {**previous, "resumed": len(resumed), "ran": 0}
    source = Path(campaign.source)
    if source.is_file() and source.resolve() != (out / "campaign.toml").resolve():
        shutil.copyfile(source, out / "campaign.toml")
    expect = identity()
    bundle = make_bundle(campaign.controllers, [Path.cwd(), campaign.base_dir])
    bar = Progress(len(cells), list(resumed.values()), campaign.name, options.progress)
    started = time.perf_counter()
    evidence_s = 0.0
    fresh: dict[str, Row] = {}
    problems: dict[str, str] = {}
    cluster: Cluster | None = None
    phases.mark("prepared_s")
    try:
        try:
            if todo:
                cluster = Cluster(options, out, expect)
                phases.mark("cluster_s")
                client = cluster.client
                fresh = collect(
                    *(client, todo, out, bar, options.worker_wait_s, bundle, phases),
                    last_submitted=_prefetch_table_writers,
                )
                phases.mark("cells_s")
                for spec in todo:  # attempts are known only now: keep them in cell.json too
                    update_record(out, spec, fresh[spec.cell_id])
                bar.close()
                rows = [resumed.get(c.cell_id) or fresh[c.cell_id] for c in cells]
                jobs = [
                    (str(r["cell"]), out / str(r["run_folder"]), campaign.rrd == "failed")
                    for r in evidence_cells(rows, out)
                ]
                begun = time.perf_counter()
                problems = rebuild(client, jobs, EVIDENCE_TIMEOUT_S) if jobs else {}
                evidence_s = time.perf_counter() - begun
                phases.mark("evidence_s")
        finally:
            bar.close()
            if cluster is not None:  # its workers end while the tables and report are written
                cluster.close_in_background()
        rows = [resumed.get(c.cell_id) or fresh[c.cell_id] for c in cells]
        write_tables(rows, out)
        write_junit(rows, out, campaign.name)
        phases.mark("tables_s")
        code = exit_code(rows)
        info: dict[str, Any] = {
            "name": campaign.name,
            "cells": len(cells),
            "resumed": len(resumed),
            "ran": len(todo),
            "wall_s": round(time.perf_counter() - started, 3),
            "evidence_s": round(evidence_s, 3),
            "evidence_problems": problems,
            "scheduler": options.scheduler or "LocalCluster",
            "workers": options.workers or (cores() if options.scheduler is None else None),
            "rrd": campaign.rrd,
            "outcomes": dict(Counter(str(r["outcome"]) for r in rows)),
            "exit_code": code,
            **expect,
        }
        if previous is not None:  # the figures of the run that made the cells kept
            made = previous.get("earlier") if not previous.get("ran") else None
            info["earlier"] = made or {k: previous.get(k) for k in ("ran", "wall_s", "scheduler")}
        write_report(rows, out, campaign, info)
        phases.mark("report_s")
    finally:
        if cluster is not None:
            cluster.close()
            phases.mark("closed_s")
    info["phases"] = dict(phases.marks)  # seconds since the process started
    info["cpu_s"] = {
        "client": round(cpu_s(), 3),  # with the LocalCluster's scheduler and nannies
        "client_by_phase": dict(phases.cpu_marks),
        "cells": round(sum(float(r.get("cpu_s") or 0.0) for r in fresh.values()), 3),
    }
    (out / "campaign.json").write_text(json.dumps(info, indent=2) + "\n")
    return rows, code, info


# -- command line -----------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    from bench.campaign.options import add_arguments as add

    add(p)


def main(args: argparse.Namespace) -> int:
    """``bench campaign``; ConfigError propagates (the caller prints it and exits 2)."""
    missing = [m for m in ("distributed", "pyarrow") if importlib.util.find_spec(m) is None]
    if missing:
        raise ConfigError(
            f"bench campaign needs {' and '.join(missing)}, which are not "
            "installed: pip install 'shield-hil[campaign]'"
        )
    if args.resume and args.out is None:
        raise ConfigError("--resume needs --out DIR (the campaign folder to resume)")
    phases = Phases()
    phases.mark("started_s")  # the interpreter and the imports of bench campaign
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
        worker_wait_s=args.worker_wait_s,
        tls_ca_file=args.tls_ca_file,
        tls_cert=args.tls_cert,
        tls_key=args.tls_key,
        dashboard=args.dashboard,
    )
    if (options.scheduler or "").startswith("tls://"):
        tls_security(options)  # the certificates are named, before anything starts
    cells = expand(campaign, options.cell_timeout_s, identity())
    phases.mark("expanded_s")
    where = options.scheduler or f"a LocalCluster of {options.workers or cores()} worker(s)"
    print(f"bench: campaign {campaign.name}: {len(cells)} cells on {where}", flush=True)
    try:
        rows, code, info = run_campaign(campaign, cells, options, phases)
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
