"""`bench export RUN --format mf4|blf|asc`: the run's CAN log in the automotive tools' formats,
read back with the tools' own libraries (asammdf, python-can's readers) frame by frame."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from asammdf import MDF
from can.util import channel2int

from bench.cli import main as bench_main
from bench.record.export import load_series
from protocol import codec
from protocol.dbc import DBC_PATH
from tests import support

DB = codec.load()
#: how close a read-back stamp must be: the format's own resolution, can.log's 1 us at most
RESOLUTION_S = {"blf": 1e-9 + 1e-12, "asc": 1e-6, "mf4": 1e-6}
READERS = {"blf": can.BLFReader, "asc": can.ASCReader}
#: python-can's MF4 reader, in a process of its own: inside the bench's processes python-can's
#: import of asammdf is refused (bench/__init__.py), in a plain python-can process it is not
MF4_READER = """
import json, sys, can
with can.io.MF4Reader(sys.argv[1]) as reader:
    print(json.dumps([dict(arbitration_id=m.arbitration_id, data=bytes(m.data).hex(),
        is_rx=m.is_rx, channel=m.channel, dlc=m.dlc, timestamp=m.timestamp,
        is_extended_id=m.is_extended_id, is_remote_frame=m.is_remote_frame,
        is_error_frame=m.is_error_frame, is_fd=m.is_fd) for m in reader]))
"""


def _python_can_mf4(path: Path) -> list[can.Message]:
    done = subprocess.run(
        [sys.executable, "-c", MF4_READER, str(path)],
        capture_output=True, text=True, check=True, env=support.env(), cwd=path.parent,
    )  # fmt: skip
    rows = json.loads(done.stdout)
    return [can.Message(**{**r, "data": bytes.fromhex(r["data"])}) for r in rows]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("logs") / "run"
    proc = support.bench("run", "exp1", "--controller", "lugre-tuned", "--out", str(out),
                         "--no-rrd", "--no-report")  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def _export(run: Path, fmt: str, out: Path) -> Path:
    assert bench_main(["export", str(run), "--format", fmt, "-o", str(out)]) == 0
    return out


def _key(msg: can.Message) -> tuple[object, ...]:
    return (msg.arbitration_id, bytes(msg.data), msg.is_rx, channel2int(msg.channel), msg.dlc)


def _read(fmt: str, path: Path) -> tuple[list[can.Message], float]:
    """The frames of ``path`` by python-can's reader of ``fmt``, and the offset of its stamps
    (python-can's MF4 reader adds the header's start time)."""
    if fmt == "mf4":
        frames = _python_can_mf4(path)
    else:
        with READERS[fmt](str(path)) as reader:
            frames = list(reader)
    offset = MDF(path).header.start_time.timestamp() if fmt == "mf4" else 0.0
    return frames, offset


@pytest.mark.parametrize("fmt", ["blf", "asc", "mf4"])
def test_every_frame_reads_back_with_its_stamp_in_simulated_time(
    run: Path, tmp_path: Path, fmt: str
) -> None:
    ref = list(can.LogReader(str(run / "can.log")))
    assert len(ref) == support.summary(run)["frames"]["logged"] > 13000
    got, offset = _read(fmt, _export(run, fmt, tmp_path / f"run.{fmt}"))
    assert len(got) == len(ref)
    assert [_key(m) for m in got] == [_key(m) for m in ref]  # id, data, direction, channel
    worst = max(abs((g.timestamp - offset) - r.timestamp) for g, r in zip(got, ref, strict=True))
    assert worst <= RESOLUTION_S[fmt]
    assert ref[-1].timestamp == pytest.approx(60.0)  # the lockstep run's own time axis
    assert {m.is_rx for m in ref} == {True, False}  # the bench's own frames are Tx


def test_the_mf4_holds_the_raw_bus_and_the_decoded_signals_with_their_units(
    run: Path, tmp_path: Path
) -> None:
    path = _export(run, "mf4", tmp_path / "run.mf4")
    mdf = MDF(path)
    summary = support.summary(run)
    start = summary["started_at"].replace("Z", "+00:00")
    assert mdf.header.start_time.isoformat(timespec="milliseconds") == start
    raw = mdf.get("CAN_DataFrame.ID")
    assert len(raw.samples) == summary["frames"]["logged"]
    assert raw.timestamps[0] == 0.0 and raw.timestamps[-1] == pytest.approx(60.0)
    series = load_series(run)
    pressure = mdf.get("ThrustCmd.ThrustPressure")
    assert pressure.unit == "MPa"
    assert np.array_equal(pressure.samples, series["thrust_pressure_MPa"])  # every step's command
    assert np.allclose(pressure.timestamps, series["t_s"], rtol=0, atol=1e-9)
    encoder = mdf.get("RigFeedback.EncoderPosition")
    assert encoder.unit == "mm"
    assert np.allclose(encoder.samples, series["position_mm"], rtol=0, atol=1e-9)
    thrust = mdf.get("ControllerDiag.ThrustForce")  # a multiplexed message's signal
    assert thrust.unit == "kN"
    assert np.allclose(thrust.samples, series["dut_thrust_kN"][: len(thrust.samples)], atol=1e-6)
    (dbc,) = mdf.attachments
    assert mdf.extract_attachment(0)[0] == DBC_PATH.read_bytes()
    assert Path(dbc.file_name).name == DBC_PATH.name


def _synthetic_run(folder: Path, mode: str | None) -> list[can.Message]:
    """A run folder whose can.log holds wall-clock stamps and the frames a real bus can carry:
    an extended id, a remote frame, an error frame, a CAN FD frame."""
    folder.mkdir()
    t0 = 1_767_000_000.123456
    frames = [
        can.Message(timestamp=t0, arbitration_id=0x20, data=bytes(range(8)), is_rx=False),
        can.Message(timestamp=t0 + 0.0123, arbitration_id=0x1ABCDEF, is_extended_id=True,
                    data=b"\x01\x02\x03"),
        can.Message(timestamp=t0 + 0.05, arbitration_id=0x30, is_remote_frame=True, dlc=4),
        can.Message(timestamp=t0 + 0.07, arbitration_id=0x7FF, is_error_frame=True,
                    data=bytes(8)),
        can.Message(timestamp=t0 + 0.1, arbitration_id=0x123, is_fd=True, bitrate_switch=True,
                    data=bytes(range(12))),
    ]  # fmt: skip
    with can.Logger(str(folder / "can.log")) as log:
        for msg in frames:
            msg.channel = "can0"
            log.on_message_received(msg)
    if mode is not None:
        (folder / "summary.json").write_text(json.dumps({"mode": mode}))
    return list(can.LogReader(str(folder / "can.log")))


@pytest.mark.parametrize("mode", ["realtime", None], ids=["in-summary", "no-summary"])
def test_a_realtime_logs_stamps_count_from_its_first_frame(
    tmp_path: Path, mode: str | None
) -> None:
    ref = _synthetic_run(tmp_path / "run", mode)
    origin = math.floor(ref[0].timestamp * 1000) / 1000
    asc = list(can.ASCReader(str(_export(tmp_path / "run", "asc", tmp_path / "r.asc"))))
    blf = list(can.BLFReader(str(_export(tmp_path / "run", "blf", tmp_path / "r.blf"))))
    mdf = MDF(_export(tmp_path / "run", "mf4", tmp_path / "r.mf4"))
    assert mdf.header.start_time.timestamp() == pytest.approx(origin, abs=1e-6)
    assert mdf.get("CAN_DataFrame.ID").timestamps[0] == pytest.approx(ref[0].timestamp - origin)
    for r, a, b in zip(ref, asc, blf, strict=True):
        assert a.timestamp == pytest.approx(r.timestamp - origin, abs=1e-6)  # relative to it
        assert b.timestamp == pytest.approx(r.timestamp, abs=1e-6)  # BLF: its header + offset
    mf4, _ = _read("mf4", tmp_path / "r.mf4")
    assert len(mf4) == len(ref) == 5
    for r, m in zip(ref, sorted(mf4, key=lambda m: m.timestamp), strict=True):
        assert m.timestamp == pytest.approx(r.timestamp, abs=1e-6)
        assert (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame) == (
            r.arbitration_id, r.is_extended_id, r.is_remote_frame, r.is_error_frame)  # fmt: skip
        if not r.is_remote_frame:
            assert bytes(m.data) == bytes(r.data)
    assert [m.is_fd for m in mf4] == [r.is_fd for r in ref]


def test_bad_exports_say_one_line_and_leave_no_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ref = _synthetic_run(tmp_path / "run", "realtime")
    assert len(ref) == 5
    (tmp_path / "empty").mkdir()
    assert bench_main(["export", str(tmp_path / "empty"), "--format", "blf"]) == 2
    assert (
        capsys.readouterr().err
        == f"bench: error: {tmp_path / 'empty'}: no can.log in the run folder\n"
    )
    assert (
        bench_main(["export", str(tmp_path / "run"), "--format", "mf4", "-o", str(tmp_path)]) == 2
    )
    assert "is a folder; give a file name" in capsys.readouterr().err
    out = tmp_path / "nowhere" / "r.asc"
    assert bench_main(["export", str(tmp_path / "run"), "--format", "asc", "-o", str(out)]) == 2
    assert capsys.readouterr().err.startswith(f"bench: error: -o {out}: cannot write it: ")
    with (tmp_path / "run" / "can.log").open("a") as log:
        log.write("this is not a frame\n")
    for fmt in ("mf4", "blf", "asc"):
        out = tmp_path / f"damaged.{fmt}"
        assert bench_main(["export", str(tmp_path / "run"), "--format", fmt, "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert "not a candump log after frame 5" in err and err.count("\n") == 1
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "run"]  # no partial file
