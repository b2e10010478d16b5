"""The recorder alone: CAN log on simulated time, channels through can.logconvert, rerun columns."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import pytest
from rerun.chunk import RrdReader

from bench.record.recorder import LOG_CHANNEL, Recorder
from protocol import codec

PERIOD_S = 0.08
STEPS = 12
WALL_T0 = 1.8e9  # the frames' own (wall-clock) time stamps: far from k*T


def _feedback(tx: codec.Transmitter, k: int) -> can.Message:
    return tx.message(
        "RigFeedback",
        {
            "RigState": "Running",
            "Step": k,
            "EncoderPosition": 0.5 * k,
            "EndStopRetracted": 0,
            "EndStopExtended": 0,
            "ThrustActive": 1,
        },
        timestamp=WALL_T0 + 0.001 * k,
    )


def _run(folder: Path, *, simulated_time: bool, flush_every: int = 5) -> Recorder:
    """A short run: per step the bench's LoadCmd and the rig's RigFeedback and RigTruth frames."""
    rec = Recorder(
        folder,
        run_name="test / recorder",
        recording_id="test-recorder",
        period_s=PERIOD_S,
        simulated_time=simulated_time,
    )
    assert rec.rerun is not None
    rec.rerun.flush_every = flush_every
    bench, rig = codec.Transmitter(), codec.Transmitter()
    for k in range(STEPS):
        rec.current_step = k
        load = bench.message(
            "LoadCmd",
            {"LoadEnable": 1, "Step": k, "LoadForce": 10.0 * k},
            timestamp=WALL_T0 + 0.001 * k,
        )
        for msg in (load, _feedback(rig, k)):
            assert rec.frame(msg) is not None
        truth = rig.message(
            "RigTruth",
            {"TruthMux": "Motion", "TruePosition": 0.5 * k, "TrueVelocity": 1.0},
            timestamp=WALL_T0,
        )
        assert rec.frame(truth) is not None
        rec.step_done(k)
    rec.close()
    return rec


def test_lockstep_log_is_stamped_with_simulated_time_on_one_channel(tmp_path: Path) -> None:
    _run(tmp_path, simulated_time=True)
    frames = list(can.LogReader(tmp_path / "can.log"))
    assert len(frames) == 3 * STEPS
    assert [m.timestamp for m in frames] == [
        pytest.approx(k * PERIOD_S) for k in range(STEPS) for _ in range(3)
    ]
    assert {m.channel for m in frames} == {LOG_CHANNEL}
    last = frames[-2]
    signals = codec.load().decode(last.arbitration_id, last.data).signals
    assert signals["Step"] == STEPS - 1 and signals["EncoderPosition"] == 0.5 * (STEPS - 1)


def test_realtime_log_keeps_the_frames_own_time(tmp_path: Path) -> None:
    _run(tmp_path, simulated_time=False)
    stamps = [m.timestamp for m in can.LogReader(tmp_path / "can.log")]
    assert stamps[0] == pytest.approx(WALL_T0) and stamps[-1] == pytest.approx(WALL_T0)


def _convert(src: Path, dst: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "can.logconvert", str(src), str(dst)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr


def test_channel_and_time_axis_survive_logconvert_to_asc_and_back(tmp_path: Path) -> None:
    _run(tmp_path, simulated_time=True)
    log = list(can.LogReader(tmp_path / "can.log"))
    _convert(tmp_path / "can.log", tmp_path / "run.asc")
    asc = list(can.LogReader(tmp_path / "run.asc"))
    assert [(m.arbitration_id, bytes(m.data)) for m in asc] == [
        (m.arbitration_id, bytes(m.data)) for m in log
    ]
    assert {m.channel for m in asc} == {0}  # ASC numbers channels from 1: "can0" is 1, read as 0
    assert [m.timestamp - asc[0].timestamp for m in asc] == [
        pytest.approx(m.timestamp, abs=1e-6) for m in log
    ]
    _convert(tmp_path / "run.asc", tmp_path / "back.log")
    assert {m.channel for m in can.LogReader(tmp_path / "back.log")} == {LOG_CHANNEL}


def _scalars(rrd: Path, path: str) -> tuple[list[int], list[float]]:
    steps: list[int] = []
    values: list[float] = []
    for chunk in RrdReader(rrd).store().stream().filter(content=path).to_chunks():
        batch = chunk.to_record_batch().to_pydict()
        steps += batch["step"]
        values += [v[0] for v in batch["Scalars:scalars"]]
    pairs = sorted(zip(steps, values, strict=True))
    return [s for s, _ in pairs], [v for _, v in pairs]


def test_rerun_gets_every_signal_of_every_step_as_columns(tmp_path: Path) -> None:
    rec = _run(tmp_path, simulated_time=True, flush_every=5)
    verify = subprocess.run(
        ["rerun", "rrd", "verify", str(tmp_path / "run.rrd")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert verify.returncode == 0, verify.stdout + verify.stderr
    rrd = tmp_path / "run.rrd"
    assert _scalars(rrd, "/rig/RigFeedback/EncoderPosition") == (
        list(range(STEPS)),
        [0.5 * k for k in range(STEPS)],
    )
    assert _scalars(rrd, "/rig/RigFeedback/RigState")[1] == [2.0] * STEPS  # "Running"
    assert _scalars(rrd, "/bench/LoadCmd/LoadForce")[1] == [10.0 * k for k in range(STEPS)]
    assert _scalars(rrd, "/rig/RigTruth/TrueVelocity")[0] == list(range(STEPS))
    assert _scalars(rrd, "/rig/RigFeedback/Step") == ([], [])  # counters and steps are not series
    # what the metrics read stays in memory too
    assert list(rec.array("RigFeedback.EncoderPosition", STEPS - 1)) == [
        0.5 * k for k in range(STEPS)
    ]


def test_can_log_writes_every_kind_of_frame_as_python_can_reads_it(tmp_path: Path) -> None:
    from bench.record.recorder import CanLog

    frames = [
        can.Message(arbitration_id=0x30, data=bytes(range(8)), is_extended_id=False, is_rx=True),
        can.Message(arbitration_id=0x1ABCDEF, data=b"\x01\x02", is_extended_id=True, is_rx=False),
        can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=8, is_extended_id=False),
        can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
    ]
    log = CanLog(tmp_path / "can.log")
    for k, msg in enumerate(frames):
        log.write(msg, k * PERIOD_S)
    log.close()
    back = list(can.LogReader(tmp_path / "can.log"))
    assert [
        (m.arbitration_id, m.is_extended_id, m.is_remote_frame, bytes(m.data), m.is_rx)
        for m in back
    ] == [
        (m.arbitration_id, m.is_extended_id, m.is_remote_frame, bytes(m.data), m.is_rx)
        for m in frames
    ]
    assert [m.timestamp for m in back] == [pytest.approx(k * PERIOD_S) for k in range(4)]
    assert frames[1].channel is None and frames[1].timestamp == 0.0  # the caller's frame is intact
