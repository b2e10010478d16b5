"""The ``bench campaign`` options: the command line and :class:`CampaignOptions`.

Light on purpose: ``bench`` builds every command's parser at start, and no other command may pay
for Dask, pyarrow or the campaign's own modules (they are imported when a campaign runs).
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from pathlib import Path

from protocol.errors import ConfigError

#: default of ``--worker-wait-s``: pending cells and no worker for this long, the rest cannot run
WORKER_WAIT_S = 120.0
WORKER_WAIT_MAX_S = 86400.0
#: Longest wall-clock limit of one cell (as ``--cell-timeout-s``).
CELL_TIMEOUT_MAX_S = 1e7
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
    tls_ca_file: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    dashboard: bool = False  # LocalCluster: serve Dask's dashboard on 127.0.0.1

    def __post_init__(self) -> None:
        if self.scheduler is not None and not _ADDRESS.fullmatch(self.scheduler):
            raise ConfigError(
                f"--scheduler {self.scheduler!r}: expected tcp://HOST:PORT or tls://HOST:PORT"
            )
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
        tls = (self.tls_ca_file, self.tls_cert, self.tls_key)
        if any(tls) and not (self.scheduler or "").startswith("tls://"):
            raise ConfigError("--tls-ca-file, --tls-cert and --tls-key go with --scheduler tls://…")
        for flag, path in zip(("--tls-ca-file", "--tls-cert", "--tls-key"), tls, strict=True):
            if path is not None and not Path(path).is_file():
                raise ConfigError(f"{flag} {path}: no such file")
        if self.dashboard and self.scheduler is not None:
            raise ConfigError("--dashboard is for the LocalCluster; a cluster has its own")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="campaign TOML (see docs/campaigns.md)")
    p.add_argument("--out", type=Path, help="campaign folder (default: a new one under campaigns/)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="tls://HOST:PORT (or tcp://, unauthenticated) of an existing Dask scheduler "
        "(default: a LocalCluster on 127.0.0.1 with TLS certificates made for the campaign)",
    )
    for flag, what in (
        ("--tls-ca-file", "the CA that signed the cluster's certificates"),
        ("--tls-cert", "this client's certificate"),
        ("--tls-key", "this client's private key (if not in --tls-cert)"),
    ):
        p.add_argument(
            flag,
            type=Path,
            metavar="PEM",
            help=f"with --scheduler tls://: {what} (default: Dask's distributed.comm.tls config)",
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
    p.add_argument(
        "--dashboard",
        action="store_true",
        help="LocalCluster: serve Dask's dashboard on 127.0.0.1 (default: no HTTP at all)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
