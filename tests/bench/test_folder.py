"""The run folder: a channel of its own unless the user names one, one writer at a time (the
lock a live process holds), a summary that keeps its outcome."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.record.folder import (
    LOCK,
    FolderBusyError,
    FolderLock,
    SummaryFile,
    essential,
    is_held,
    new_run_id,
    resolve_bus,
    run_folder,
)
from protocol.errors import ConfigError
from tests import support


@pytest.mark.parametrize("spec", ["virtual", "zenoh", "zenoh?open_timeout_s=5"])
def test_a_bus_without_a_channel_gets_one_unique_to_the_run(spec: str) -> None:
    first, second = resolve_bus(spec, new_run_id()), resolve_bus(spec, new_run_id())
    assert first != second
    assert first.split("?")[0].split(":")[1].startswith("run_")
    assert "shield_hil" not in first


@pytest.mark.parametrize(
    ("spec", "expected"), [("zenoh:exp1", "zenoh:exp1"), ("virtual:a", "virtual:a")]
)
def test_a_named_channel_is_kept(spec: str, expected: str) -> None:
    assert resolve_bus(spec, new_run_id()) == expected


def _holder(folder: Path) -> subprocess.Popen[str]:
    """Another process holding ``folder``'s lock until its stdin closes."""
    code = (
        "import sys; from pathlib import Path; from bench.record.folder import FolderLock; "
        f"lock = FolderLock(Path({str(folder)!r})).acquire(); print('held', flush=True); "
        "sys.stdin.read()"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=support.env(),
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def test_a_live_holder_keeps_the_folder_and_its_death_frees_it(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "summary.json").write_text('{"outcome": "running"}')
    assert is_held(folder) is None  # no lock file: written by an older bench
    holder = _holder(folder)
    try:
        assert is_held(folder) is True
        with pytest.raises(
            FolderBusyError, match=rf"a run is still running in it \(pid {holder.pid}\)"
        ):
            run_folder("s", "lugre", folder, overwrite=True, lock=FolderLock(folder))
        assert (folder / "summary.json").exists()  # --overwrite touched nothing
    finally:
        holder.kill()  # SIGKILL: the kernel drops the lock
        holder.communicate()
    assert is_held(folder) is False
    lock = FolderLock(folder)
    assert run_folder("s", "lugre", folder, overwrite=True, lock=lock) == folder
    try:
        assert not (folder / "summary.json").exists() and (folder / LOCK).exists()
        assert is_held(folder) is True
    finally:
        lock.release()


def test_a_folder_name_too_long_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"a folder name of 300 bytes is too long") as err:
        run_folder("s", "lugre", tmp_path / ("x" * 300), overwrite=False)
    assert "\n" not in str(err.value)


def test_a_summary_that_cannot_grow_keeps_its_outcome(tmp_path: Path) -> None:
    """No room reserved (a full disk at the start): the last write still leaves the outcome."""
    file = SummaryFile(tmp_path)
    file.path.write_text("{}")  # nothing reserved after it
    big = {"outcome": "error", "reasons": ["disk full"], "scenario": "s", "blob": "x" * 10_000}
    file.write(big)
    assert json.loads(file.path.read_text())["reasons"] == ["disk full"]
    assert essential(big) == {
        "scenario": "s",
        "outcome": "error",
        "reasons": ["disk full"],
        "metrics": {},
    }
