"""A run's CAN log in the formats the automotive tools read: MF4, BLF and ASC.

``bench export RUN --format mf4|blf|asc`` (:func:`bench.record.export.write_export`) writes every
frame of the run's ``can.log``, in order, with its id, data, direction and channel:

* ``mf4``: ASAM MDF 4.10 (asammdf), for CANape, asammdf's GUI and python-can's ``MF4Reader``.
  The raw bus is the standard's bus logging group ``CAN_DataFrame`` (and ``CAN_RemoteFrame``,
  ``CAN_ErrorFrame`` when the log holds such frames) with the DBC attached; beside it every
  message's signals decoded with the DBC, units included (asammdf's ``extract_bus_logging``:
  ``ThrustCmd.ThrustPressure`` in MPa, ``ControllerDiag.ThrustForce`` in kN, ...). Every frame
  on the bus is decoded, one that failed the E2E check too (the CSV export drops those).
* ``blf``: Vector's binary logging format (python-can's ``BLFWriter``, stamps to 1 ns).
* ``asc``: Vector's ASCII log (python-can's ``ASCWriter``, stamps to 1 us).

Time stamps: a lockstep run's are the simulated time of ``can.log`` (t = k T from 0: a 60 s run
spans 60 s however fast it ran); a realtime run's are its wall-clock receive times, relative to
the first frame's (to the whole millisecond, the resolution of a BLF header's start). The mode is
``summary.json``'s; a run folder without one counts as lockstep when its first stamp is below a
year. The MF4 header's start time is the run's ``started_at`` in lockstep (else the first frame's
time); a BLF of a lockstep run has no start date (its time axis is the simulated one), an ASC's
trigger block starts at the epoch.

python-can's own ``MF4Writer`` is not used for the raw bus: it stamps each frame relative to the
wall clock when the file was opened (a simulated time becomes -1.8e9 s) and appends frame by
frame (7 s for exp1's 13 527 frames; this export, reading can.log included, takes 0.6 s).
"""

from __future__ import annotations

import datetime
import json
import math
import os
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np
from can.util import channel2int, len2dlc

from protocol.dbc import DBC_PATH
from protocol.errors import ConfigError

LOG_FORMATS = ("mf4", "blf", "asc")
#: a first stamp below this is a simulated time (a run folder without ``summary.json``)
SIMULATED_BELOW_S = 365 * 86400.0
_KINDS = ("CAN_DataFrame", "CAN_RemoteFrame", "CAN_ErrorFrame")


@dataclass(frozen=True)
class TimeBase:
    """The time axis of an exported log: a frame's stamp is ``timestamp - origin_s``."""

    origin_s: float
    start: datetime.datetime  # the measurement's start (the MF4 header)
    simulated: bool


def time_base(summary: dict[str, Any], first_stamp_s: float) -> TimeBase:
    """The time axis of a run from its summary (``mode``, ``started_at``) and its first stamp."""
    mode = summary.get("mode")
    simulated = mode == "lockstep" if mode is not None else first_stamp_s < SIMULATED_BELOW_S
    if not simulated:
        origin = math.floor(first_stamp_s * 1000.0) / 1000.0
        return TimeBase(origin, datetime.datetime.fromtimestamp(origin, datetime.UTC), False)
    started = summary.get("started_at")
    try:
        start = datetime.datetime.fromisoformat(str(started).replace("Z", "+00:00"))
    except ValueError:
        start = datetime.datetime.fromtimestamp(0.0, datetime.UTC)
    if start.tzinfo is None:
        start = start.replace(tzinfo=datetime.UTC)
    return TimeBase(0.0, start, True)


def _summary(run_dir: Path) -> dict[str, Any]:
    try:
        doc = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def write_bus_log(
    run_dir: Path,
    read_log: Callable[[Path], Iterator[can.Message]],
    path: Path,
    fmt: str,
) -> Path:
    """Write the frames of ``run_dir``'s ``can.log`` (read by ``read_log``) to ``path`` as
    ``fmt`` (``mf4``, ``blf``, ``asc``); returns ``path``. The file appears whole or not at all.

    :raises ConfigError: an unknown format, no ``can.log``, a damaged log, asammdf missing (MF4),
        a file that cannot be written.
    """
    if fmt not in LOG_FORMATS:
        raise ConfigError(f"--format {fmt!r} is not one of {', '.join(LOG_FORMATS)}")
    log = run_dir / "can.log"
    if not log.is_file():
        raise ConfigError(f"{run_dir}: no can.log in the run folder")
    messages = read_log(log)
    first = next(messages, None)
    base = time_base(_summary(run_dir), first.timestamp if first is not None else 0.0)
    frames = messages if first is None else _chain(first, messages)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex[:8]}.{fmt}"
    try:
        written = WRITERS[fmt](frames, tmp, base)
        os.replace(written, path)
    except OSError as err:  # a folder that is not there, a file, no permission, a full disk
        raise ConfigError(f"-o {path}: cannot write it: {err.strerror or err}") from err
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _chain(first: can.Message, rest: Iterator[can.Message]) -> Iterator[can.Message]:
    yield first
    yield from rest


def _write_blf(frames: Iterable[can.Message], path: Path, base: TimeBase) -> Path:
    writer = can.BLFWriter(str(path))
    writer.start_timestamp = base.origin_s  # else the first frame's: a lockstep t_0 = 0 is kept
    try:
        for msg in frames:
            writer.on_message_received(msg)
    finally:
        writer.stop()
    return path


def _write_asc(frames: Iterable[can.Message], path: Path, base: TimeBase) -> Path:
    writer = can.ASCWriter(str(path))
    try:  # the first event starts the trigger block: its stamp is the origin of the times
        axis = "simulated time t = k T (lockstep)" if base.simulated else "wall clock (realtime)"
        writer.log_event(f"shield-hil run, {axis}", base.origin_s)
        for msg in frames:
            writer.on_message_received(msg)
    finally:
        writer.stop()
    return path


def _write_mf4(frames: Iterable[can.Message], path: Path, base: TimeBase) -> Path:
    try:
        from asammdf import MDF, Signal, Source
    except ImportError as err:
        raise ConfigError(
            "--format mf4 needs asammdf (pip install 'shield-hil[fmi]'); blf and asc need "
            "python-can only"
        ) from err
    rows: dict[str, list[can.Message]] = {kind: [] for kind in _KINDS}
    for msg in frames:
        kind = (
            "CAN_ErrorFrame"
            if msg.is_error_frame
            else "CAN_RemoteFrame"
            if msg.is_remote_frame
            else "CAN_DataFrame"
        )
        rows[kind].append(msg)
    source = Source(
        source_type=Source.SOURCE_BUS,
        bus_type=Source.BUS_TYPE_CAN,
        name="CAN",
        path="CAN",
        comment="the bench's CAN bus (can.log)",
    )
    raw = [
        Signal(
            name=kind,
            samples=_bus_samples(kind, msgs),
            timestamps=np.array([m.timestamp - base.origin_s for m in msgs], dtype="<f8"),
            source=source,
        )
        for kind, msgs in rows.items()
        if msgs or kind == "CAN_DataFrame"
    ]
    mdf = MDF(version="4.10")
    mdf.header.start_time = base.start
    for signal in raw:
        mdf.append(signal)
    out = mdf
    if rows["CAN_DataFrame"]:  # the decoded signals beside the raw bus, in one file
        out = mdf.extract_bus_logging({"CAN": [(str(DBC_PATH), 0)]})
        out.header.start_time = base.start
        for signal in raw:
            out.append(signal)
    out.attach(DBC_PATH.read_bytes(), file_name=DBC_PATH.name, comment="the bus's DBC")
    axis = "simulated time t = k T (lockstep)" if base.simulated else "wall clock (realtime)"
    out.header.comment = f"shield-hil run: the bench's CAN bus ({DBC_PATH.name}); {axis}"
    written = Path(out.save(path, overwrite=True, compression=2))
    out.close()
    mdf.close()
    return written


def _bus_samples(kind: str, msgs: list[can.Message]) -> np.ndarray:
    """The records of bus logging group ``kind`` (ASAM MDF 4 bus logging: ``<kind>.ID`` ...)."""
    width = max([8, *(len(m.data) for m in msgs)])
    fields: list[tuple[Any, ...]] = [
        (f"{kind}.BusChannel", "<u1"),
        (f"{kind}.ID", "<u4"),
        (f"{kind}.IDE", "<u1"),
        (f"{kind}.DLC", "<u1"),
        (f"{kind}.Dir", "<u1"),
    ]
    remote = kind == "CAN_RemoteFrame"
    if not remote:
        fields += [
            (f"{kind}.DataLength", "<u1"),
            (f"{kind}.DataBytes", "<u1", (width,)),
            (f"{kind}.EDL", "<u1"),
            (f"{kind}.BRS", "<u1"),
            (f"{kind}.ESI", "<u1"),
        ]
    out = np.zeros(len(msgs), dtype=np.dtype(fields))
    out[f"{kind}.BusChannel"] = [channel2int(m.channel) or 0 for m in msgs]
    out[f"{kind}.ID"] = [m.arbitration_id for m in msgs]
    out[f"{kind}.IDE"] = [int(m.is_extended_id) for m in msgs]
    out[f"{kind}.DLC"] = [len2dlc(len(m.data)) if m.is_fd else m.dlc for m in msgs]
    out[f"{kind}.Dir"] = [0 if m.is_rx else 1 for m in msgs]  # 0 Rx, 1 Tx
    if not remote:
        out[f"{kind}.DataLength"] = [len(m.data) for m in msgs]
        data = np.zeros((len(msgs), width), dtype=np.uint8)
        for i, m in enumerate(msgs):
            data[i, : len(m.data)] = np.frombuffer(bytes(m.data), dtype=np.uint8)
        out[f"{kind}.DataBytes"] = data
        out[f"{kind}.EDL"] = [int(m.is_fd) for m in msgs]
        out[f"{kind}.BRS"] = [int(m.is_fd and m.bitrate_switch) for m in msgs]
        out[f"{kind}.ESI"] = [int(m.is_fd and m.error_state_indicator) for m in msgs]
    return out


WRITERS: dict[str, Callable[[Iterable[can.Message], Path, TimeBase], Path]] = {
    "mf4": _write_mf4,
    "blf": _write_blf,
    "asc": _write_asc,
}
