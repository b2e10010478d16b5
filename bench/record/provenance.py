"""Where a run came from: when it started, the command line, the package version, the git commit,
and the DBC it spoke. ``provenance(argv)`` is the block ``summary.json`` carries so that a result
can be traced back to the code and the protocol that produced it.
"""

from __future__ import annotations

import hashlib
import shlex
import subprocess
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

DISTRIBUTION = "shield-hil"
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding bench/, protocol/, ...
DBC_PATH = PACKAGE_ROOT / "protocol" / "shield_hil.dbc"


def package_version() -> str:
    """The installed version of the project, or ``"unknown"`` when it is not installed."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "unknown"


def git_commit(root: Path = PACKAGE_ROOT) -> str | None:
    """The commit of the checkout the code runs from (``+dirty`` if it has local changes).

    ``None`` when the code does not run from a git checkout (an installed wheel) or git is
    missing: a trace must never stop a run.
    """
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--verify", "HEAD"],
            capture_output=True, text=True, timeout=10, check=False,
        )  # fmt: skip
        if head.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=10, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.strip()
    return f"{commit}+dirty" if status.returncode == 0 and status.stdout.strip() else commit


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes, hex."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def utc_now() -> str:
    """The current time in UTC, ISO 8601 with a ``Z`` (``2026-12-16T08:00:00.123Z``)."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def provenance(argv: Sequence[str] | None = None, *, dbc_path: Path = DBC_PATH) -> dict[str, Any]:
    """The trace of a run started now by ``argv`` (default ``sys.argv``).

    Keys: ``started_at`` (UTC), ``command`` (the command line, shell-quoted), ``argv``,
    ``version`` (the package), ``git_commit`` (or ``None``), ``python``, ``dbc`` (file name)
    and ``dbc_sha256``.
    """
    args = list(sys.argv if argv is None else argv)
    if args and Path(args[0]).name == "__main__.py":  # python -m PACKAGE: say so, not the path
        args = ["python", "-m", Path(args[0]).parent.name, *args[1:]]
    return {
        "started_at": utc_now(),
        "command": shlex.join(args),
        "argv": args,
        "version": package_version(),
        "git_commit": git_commit(),
        "python": sys.version.split()[0],
        "dbc": dbc_path.name,
        "dbc_sha256": file_sha256(dbc_path),
    }
