"""The run folder: its name, the refusal to mix two runs, the bus channel of the run, summary.json.

``summary.json`` is written at the start of a run with room reserved on disk (trailing blanks are
valid JSON), and later rewritten in place, so that the outcome still reaches the disk when the
disk has filled up during the run.

One writer per folder: a live run holds an exclusive ``flock`` on the folder's ``.lock`` file
(:class:`FolderLock`) for as long as it runs. The kernel drops it when the process ends, however
it ends, so a dead run never holds its folder, and ``bench runs`` tells a run still running from
one that died (its summary says ``running`` but nobody holds the lock).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError

RECORDINGS = Path("recordings")
SUMMARY = "summary.json"
RESERVED_BYTES = 256 * 1024
#: files a run writes; one of them in a folder means a run already lives there
RUN_FILES = ("summary.json", "can.log", "run.rrd", "scenario.toml", "series.npz")
#: the lock file a live run (or campaign) holds in its folder
LOCK = ".lock"
#: longest name of one folder in a path (bytes; most file systems allow 255)
NAME_MAX_BYTES = 255


def resolve_bus(spec: str, run_id: str) -> str:
    """The bus of the run: ``virtual`` and ``zenoh`` without a channel get one unique to it."""
    from protocol import bus as bus_mod  # python-can: only when a run is made (a fast start-up)

    parsed = bus_mod.parse_bus_spec(spec)  # fills in the default channel when none is named
    named = ":" in spec.partition("?")[0]
    if parsed.interface in ("virtual", "zenoh") and not named:
        return str(bus_mod.BusSpec(parsed.interface, f"run_{run_id}", parsed.options))
    return str(parsed)


def new_run_id() -> str:
    return uuid.uuid4().hex[:10]


def check_path(path: Path | str, option: str = "--out") -> Path:
    """``path`` if every part of it is a name the file system can hold (and it can be looked up).

    :raises ConfigError: a part longer than :data:`NAME_MAX_BYTES`, or a path the system refuses
        to look up (named as ``option``, with the system's reason).
    """
    folder = Path(path)
    for part in folder.parts:
        size = len(os.fsencode(part))
        if size > NAME_MAX_BYTES:
            raise ConfigError(
                f"{option} {str(folder)[:60]}...: a folder name of {size} bytes is too long "
                f"(at most {NAME_MAX_BYTES})"
            )
    try:
        folder.exists()
    except OSError as err:
        raise ConfigError(f"{option} {folder}: {err.strerror or err}") from err
    return folder


class FolderBusyError(ConfigError):
    """The folder is held by a live run (or campaign) of another process."""


class FolderLock:
    """An exclusive ``flock`` on ``folder/.lock``, held until :meth:`release` or this process ends.

    The file keeps the holder's pid (for the refusal's message); it is never deleted, so that
    two processes always lock the same file.
    """

    def __init__(self, folder: Path, what: str = "run") -> None:
        self.path = Path(folder) / LOCK
        self.what = what
        self._fd: int | None = None

    def acquire(self, option: str = "--out") -> FolderLock:
        """:raises FolderBusyError: another live process holds the folder (one line)."""
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno not in (errno.EWOULDBLOCK, errno.EACCES):
                raise
            holder = _holder(self.path)
            raise FolderBusyError(
                f"{option} {self.path.parent}: a {self.what} is still running in it"
                f"{f' (pid {holder})' if holder else ''}; wait for it to end or choose "
                "another folder"
            ) from None
        with contextlib.suppress(OSError):  # a full disk: the lock holds without the pid
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the last descriptor drops the flock
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _holder(path: Path) -> str:
    with contextlib.suppress(OSError, UnicodeDecodeError):
        text = path.read_text().strip()
        return text if text.isdigit() else ""
    return ""


def is_held(folder: Path) -> bool | None:
    """True when a live process holds ``folder``'s lock, False when nobody does, None when the
    folder has no lock file (written by an older bench) or it cannot be opened."""
    try:
        fd = os.open(Path(folder) / LOCK, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)  # also drops the shared lock just taken
    return False


def output_folder(path: Path | str, option: str = "--out") -> Path:
    """Create a command's output folder ``path`` (and its parents); returns it.

    :raises ConfigError: ``path`` is a file, or cannot be created (with the system's reason),
        named as the command-line ``option`` that gave it.
    """
    folder = check_path(path, option)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{option} {folder}: is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(
            f"{option} {folder}: cannot create the folder: {err.strerror or err}"
        ) from err
    return folder


def run_folder(
    scenario: str,
    controller: str,
    out: Path | None,
    *,
    overwrite: bool,
    root: Path | None = None,
    lock: FolderLock | None = None,
) -> Path:
    """Create the run folder: ``out``, or a new one under ``recordings/``; with ``lock``, take
    the folder's lock first (a live run's folder is never touched).

    :raises ConfigError: ``out`` is a file, or holds another run and ``overwrite`` is false.
    :raises FolderBusyError: a live run holds ``out`` (``--overwrite`` or not).
    """
    if out is not None:
        folder = check_path(out)
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"--out {folder}: is a file, not a folder")
        held = [name for name in RUN_FILES if (folder / name).exists()]
        if lock is not None:
            output_folder(folder)
            lock.path = folder / LOCK
            lock.acquire()
        try:
            if held and not overwrite:
                raise ConfigError(
                    f"--out {folder}: holds another run ({', '.join(held)}); pass "
                    "--overwrite to replace it, or choose another folder"
                )
            if held:
                for path in folder.iterdir():
                    if path.is_file() and path.name != LOCK:
                        path.unlink()
        except BaseException:
            if lock is not None:
                lock.release()
            raise
    else:
        base = root if root is not None else Path.cwd() / RECORDINGS
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        law = controller.replace(":", "_").replace("/", "_")
        folder = base / f"{stamp}_{scenario}_{law}"
        n = 1
        while folder.exists():
            n += 1
            folder = base / f"{stamp}_{scenario}_{law}_{n}"
        output_folder(folder)
        if lock is not None:
            lock.path = folder / LOCK
            lock.acquire()
    return output_folder(folder)


def write_interrupted(out: Path | str, reason: str, **info: Any) -> None:
    """``summary.json`` of a run interrupted before it began, into ``out`` when that folder is
    free (no run in it, nobody holding it); nothing otherwise. Never raises."""
    from bench.record.summary import with_outcome

    folder = Path(out)
    with contextlib.suppress(OSError, ConfigError):
        check_path(folder)
        if folder.exists() and any((folder / name).exists() for name in RUN_FILES):
            return
        folder.mkdir(parents=True, exist_ok=True)
        with FolderLock(folder):
            data = with_outcome({**info, "metrics": {}, "interrupted": True}, "error", [reason])
            (folder / SUMMARY).write_text(_dumps(data))


class SummaryFile:
    """``summary.json`` of a run, rewritten in place over space reserved at the start."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / SUMMARY

    def reserve(self, data: dict[str, Any]) -> None:
        """Write ``data`` and reserve room after it; on a full disk, ``data`` alone (or nothing:
        the OSError of writing it goes to the caller)."""
        text = _dumps(data).encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        try:
            view = memoryview(text)
            while view:
                view = view[os.write(fd, view) :]
            try:
                padding = b" " * max(0, RESERVED_BYTES - len(text))
                while padding:
                    padding = padding[os.write(fd, padding) :]
            except OSError:  # a full disk: the summary without room after it
                os.ftruncate(fd, len(text))
        finally:
            os.close(fd)

    def write(self, data: dict[str, Any]) -> None:
        """Write ``data``; in place (no new disk blocks) when it fits the reserved room. On a
        full disk with no room reserved, the file is cut to nothing first (freeing its blocks)
        and the outcome and reasons alone written (:func:`essential`)."""
        text = _dumps(data)
        try:
            size = self.path.stat().st_size
        except OSError:
            size = 0
        if len(text.encode()) <= size:
            with open(self.path, "r+b") as f:
                f.write(text.encode())
                f.write(b" " * (size - len(text.encode())))
                with contextlib.suppress(OSError):
                    f.flush()
                    os.fsync(f.fileno())
            return
        tmp = self.path.with_suffix(".json.tmp")
        try:
            tmp.write_text(text)
            os.replace(tmp, self.path)
        except OSError:
            with contextlib.suppress(OSError):
                tmp.unlink()
            try:
                with open(self.path, "w", encoding="utf-8") as f:
                    f.write(_dumps(essential(data)))
            except OSError:  # not even that: no half summary that says nothing
                with contextlib.suppress(OSError):
                    self.path.unlink()
                raise


def essential(data: dict[str, Any]) -> dict[str, Any]:
    """What a summary must keep when there is no room for more: who ran what, the outcome."""
    keys = ("started_at", "scenario", "controller", "seed", "bus", "mode", "pid", "outcome")
    out = {key: data[key] for key in keys if key in data}
    out["reasons"] = list(data.get("reasons", []))[:20]
    out["metrics"] = {}
    return out


def _dumps(data: dict[str, Any]) -> str:
    return json.dumps(data, indent=2, default=str) + "\n"


def trim_partial_line(path: Path) -> None:
    """Cut a text log back to its last whole line (a full disk may leave half of one)."""
    try:
        with open(path, "rb+") as f:
            size = f.seek(0, os.SEEK_END)
            if size == 0:
                return
            f.seek(max(0, size - 4096))
            tail = f.read()
            if tail.endswith(b"\n"):
                return
            cut = tail.rfind(b"\n")
            f.truncate(size - len(tail) + cut + 1 if cut >= 0 else max(0, size - len(tail)))
    except OSError:
        pass
