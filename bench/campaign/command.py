"""``bench campaign``: a run matrix fanned out on Dask, collected into one table and report.

Without ``--scheduler`` a ``distributed.LocalCluster`` on 127.0.0.1 (no dashboard) runs one
single-threaded worker process per core; with ``--scheduler tcp://HOST:PORT`` the cells go to an
existing cluster. Each cell is one ordinary ``bench run`` subprocess on a worker
(:mod:`bench.campaign.cell`), whose run folder comes back as zip bytes and lands in
``DIR/runs/<cell>/``. A worker that dies mid-cell has its cell re-run elsewhere by Dask; a cell
whose worker keeps dying, that hangs past its timeout, or whose run errors is one row with its
outcome. Exit code: 0 every cell passed, 1 some failed, 3 some could not run.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import shutil
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from bench.campaign.cells import CellSpec, expand
from bench.campaign.dask_fanout import (
    WORKER_WAIT_MAX_S,
    WORKER_WAIT_S,
    ClusterUnavailableError,
    Progress,
    collect,
    cores,
    dask_client,
)
from bench.campaign.file import CELL_TIMEOUT_MAX_S, Campaign, load_campaign
from bench.campaign.results import (
    Row,
    completed_row,
    exit_code,
    update_record,
    write_junit,
    write_tables,
)
from bench.record.folder import output_folder
from protocol.errors import ConfigError

EXIT_UNAVAILABLE = 3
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
    worker_wait_s: float = WORKER_WAIT_S

    def __post_init__(self) -> None:
        if self.scheduler is not None and not _ADDRESS.fullmatch(self.scheduler):
            raise ConfigError(f"--scheduler {self.scheduler!r}: expected tcp://HOST:PORT")
        if self.workers is not None and not 1 <= self.workers <= 1024:
            raise ConfigError(f"--workers {self.workers}: valid: 1 to 1024")
        if self.cell_timeout_s is not None and not 0 < self.cell_timeout_s < CELL_TIMEOUT_MAX_S:
            raise ConfigError(
                f"--cell-timeout-s {self.cell_timeout_s}: valid: > 0 and < {CELL_TIMEOUT_MAX_S:g}"
            )
        if not 0 < self.worker_wait_s <= WORKER_WAIT_MAX_S:
            raise ConfigError(
                f"--worker-wait-s {self.worker_wait_s}: valid: > 0 and <= {WORKER_WAIT_MAX_S:g}"
            )


def run_campaign(
    campaign: Campaign, cells: Sequence[CellSpec], options: CampaignOptions
) -> tuple[list[Row], int, dict[str, Any]]:
    """Run every cell not already complete (with ``resume``); write the results; exit code."""
    from bench.campaign.report import write_report

    out = output_folder(options.out)
    source = Path(campaign.source)
    if source.is_file() and source.resolve() != (out / "campaign.toml").resolve():
        shutil.copyfile(source, out / "campaign.toml")
    resumed = {
        c.cell_id: row
        for c in cells
        if options.resume and (row := completed_row(out, c)) is not None
    }
    todo = [c for c in cells if c.cell_id not in resumed]
    bar = Progress(len(cells), list(resumed.values()), campaign.name, options.progress)
    started = time.perf_counter()
    try:
        if todo:
            with dask_client(options.scheduler, options.workers, options.worker_wait_s) as client:
                fresh = collect(client, todo, out, bar, options.worker_wait_s)
                for spec in todo:  # attempts are known only now: keep them in cell.json too
                    update_record(out, spec, fresh[spec.cell_id])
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
        "--worker-wait-s",
        type=float,
        default=WORKER_WAIT_S,
        metavar="S",
        help="how long pending cells wait with no Dask worker connected (and, with --scheduler, "
        f"for --workers at the start) before they are errors (default {WORKER_WAIT_S:g})",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="skip cells whose run folder in --out is complete (pass or fail)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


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
