"""The trace a run's summary carries: start time, command, version, commit, DBC hash."""

from __future__ import annotations

import hashlib
import shlex
import shutil
import subprocess
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

import pytest

from bench.record.provenance import DBC_PATH, git_commit, package_version, provenance


def test_provenance_names_time_command_version_and_dbc() -> None:
    argv = ["bench", "run", "exp1", "--out", "my runs/a b"]
    trace = provenance(argv)
    started = datetime.fromisoformat(trace["started_at"].replace("Z", "+00:00"))
    assert started.utcoffset() == UTC.utcoffset(None)
    assert trace["started_at"].endswith("Z")
    assert shlex.split(trace["command"]) == argv and trace["argv"] == argv
    assert trace["dbc"] == "shield_hil.dbc"
    assert trace["dbc_sha256"] == hashlib.sha256(DBC_PATH.read_bytes()).hexdigest()
    assert trace["version"] == package_version()


def test_python_dash_m_is_named_as_such() -> None:
    trace = provenance(["/somewhere/bench/__main__.py", "runs"])
    assert trace["argv"] == ["python", "-m", "bench", "runs"]


def test_the_dbc_hash_follows_the_file(tmp_path: Path) -> None:
    copy = tmp_path / "shield_hil.dbc"
    copy.write_bytes(DBC_PATH.read_bytes())
    same = provenance(["bench"], dbc_path=copy)["dbc_sha256"]
    copy.write_bytes(DBC_PATH.read_bytes() + b"\n")
    assert same == provenance(["bench"])["dbc_sha256"]
    assert provenance(["bench"], dbc_path=copy)["dbc_sha256"] != same


def test_package_version_is_the_installed_one() -> None:
    try:
        expected = metadata.version("shield-hil")
    except metadata.PackageNotFoundError:
        expected = "unknown"
    assert package_version() == expected


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_git_commit_of_a_checkout_clean_dirty_and_none(tmp_path: Path) -> None:
    assert git_commit(tmp_path) is None  # not a checkout
    env = ["-c", "user.name=t", "-c", "user.email=t@example.org"]

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", *env, "-C", str(tmp_path), *args], capture_output=True, text=True, check=True
        )
        return done.stdout.strip()

    git("init", "-q")
    (tmp_path / "a.txt").write_text("one\n")
    git("add", "a.txt")
    git("commit", "-q", "-m", "one")
    head = git("rev-parse", "HEAD")
    assert git_commit(tmp_path) == head
    (tmp_path / "a.txt").write_text("two\n")
    assert git_commit(tmp_path) == f"{head}+dirty"
