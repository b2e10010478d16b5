"""The repository speaks of the product alone: no file it tracks names a path of one machine.

An absolute path under a home, work, temporary or root directory, or a path that climbs out of
the repository to a sibling folder of notes, means a file works only where it was written (or
leaks where that was). Temporary files come from `tempfile`/`tmp_path`, never a literal path.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# Directories whose absolute paths belong to one machine. The pattern only matches a path that
# starts there (`/tmp/x`, `"/home/me"`), not a URL or a relative path that merely contains the word.
_MACHINE_DIRS = ("work", "tmp", "root", "home", "Users")
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:" + "|".join(_MACHINE_DIRS) + r")/")
OUTSIDE_REPO = re.compile(r"\.\./" + "shared")

# This file spells the patterns out in its examples below.
ALLOWED = frozenset({"tests/test_paths.py"})


def offending_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of every line that names a machine path or a folder outside the repo."""
    return [
        (number, line.strip())
        for number, line in enumerate(text.splitlines(), start=1)
        if MACHINE_PATH.search(line) or OUTSIDE_REPO.search(line)
    ]


def _tracked_files() -> list[str]:
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout: no list of tracked files")
    out = subprocess.run(
        ["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True
    ).stdout
    return [name for name in out.decode().split("\0") if name]


@pytest.mark.parametrize(
    "line",
    [
        "see /work/shared/DESIGN.md",
        "log = '/tmp/run.log'",
        'Path("/home/me/rig.toml")',
        "cd /root/bench",
        "(`../shared/paper/`)",
        "endpoint unixsock-stream//tmp/x.sock",
    ],
)
def test_checker_flags_machine_paths(line: str) -> None:
    assert offending_lines(f"first line\n{line}\n") == [(2, line)]


@pytest.mark.parametrize(
    "line",
    [
        "recordings/<run>/run.rrd",
        "https://example.org/home/index.html",
        "bench/tmp/ is ignored",
        "~/work/ is the reader's own",
        "tmp_path / 'work'",
    ],
)
def test_checker_leaves_product_paths_alone(line: str) -> None:
    assert offending_lines(line) == []


def test_no_tracked_file_names_a_machine_path() -> None:
    found = []
    for name in _tracked_files():
        if name in ALLOWED:
            continue
        path = REPO / name
        if not path.is_file():  # deleted in the work tree, not yet committed
            continue
        text = path.read_bytes().decode("utf-8", errors="replace")
        found += [f"{name}:{number}: {line}" for number, line in offending_lines(text)]
    assert not found, "machine paths in tracked files:\n" + "\n".join(found)
