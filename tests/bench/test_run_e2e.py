"""`bench run` end to end: real processes, real zenoh sessions, real files read by their tools."""

from __future__ import annotations

import signal
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bench.pytest_plugin import decoded, read_frames
from bench.run.runner import ALONE_OWN_MESH, RunOptions, run_scenario
from bench.scenario.load import load_scenario, with_faults
from protocol import codec, realtime
from tests import support
from tests.support import CommandForks

DB = codec.load()


@pytest.mark.slow
def test_exp1_over_zenoh_three_processes_leaves_a_consistent_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = support.bench(
        "run",
        "exp1",
        "--bus",
        f"zenoh:e2e_{uuid.uuid4().hex[:8]}",
        "--out",
        str(out),
        "--controller",
        "lugre-tuned",
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "outcome: pass" in proc.stdout and f"folder: {out}" in proc.stdout
    summary = support.summary(out)
    for key in (
        "scenario",
        "controller",
        "seed",
        "bus",
        "mode",
        "period_s",
        "duration_s",
        "steps",
        "wall_s",
        "realtime_factor",
        "metrics",
        "frames",
        "safety",
        "outcome",
        "reasons",
    ):
        assert key in summary, key
    assert summary["outcome"] == "pass" and summary["reasons"] == []
    assert summary["steps"] == 751 and summary["mode"] == "lockstep"
    assert summary["processes"]["rig"]["pid"] != summary["processes"]["controller"]["pid"]
    assert summary["security"]["alone_on_bus"] == ALONE_OWN_MESH
    support.rrd_verifies(out)
    from rerun.chunk import RrdReader

    reader = RrdReader(str(out / "run.rrd"))  # the blueprint travels inside the recording
    # the opening layout, and at the end the same without the views this run gave no data
    assert [b.application_id for b in reader.blueprints()] == ["shield_hil_bench"] * 2
    assert [r.application_id for r in reader.recordings()] == ["shield_hil_bench"]
    positions = [float(f["EncoderPosition"]) for f in decoded(out, "RigFeedback")]
    assert positions[-1] == pytest.approx(summary["metrics"]["final_position_mm"], abs=1e-9)
    assert support.log_reads(out) > 0  # every frame of the log decodes with the project's DBC
    assert (out / "scenario.toml").read_text().startswith('name = "exp1"')
    # the bench's own judgement: e_k = encoder position - r(t_k), r from the scenario file
    from bench.run.series import load_series
    from bench.scenario.load import parse_scenario

    series = load_series(out)
    resolved = parse_scenario((out / "scenario.toml").read_text(), "scenario.toml")
    reference = [resolved.reference_mm(t) for t in series["t_s"]]
    assert series["reference_mm"].tolist() == reference
    assert (series["error_mm"] == series["position_mm"] - series["reference_mm"]).all()
    assert series["position_mm"].tolist() == positions
    # the controller's own trajectory, compared (never judged): it meets r after each blend
    assert 0.0 <= summary["metrics"]["dut_reference_offset_mm_max"] < 0.5


def _payloads(folder: Path) -> dict[int, list[bytes]]:
    by_id: dict[int, list[bytes]] = {}
    for msg in read_frames(folder):
        by_id.setdefault(msg.arbitration_id, []).append(bytes(msg.data))
    return by_id


def test_lockstep_is_deterministic_for_a_seed(tmp_path: Path) -> None:
    scenario = with_faults(
        replace(load_scenario("exp2"), duration_s=16.0),  # 200 steps: ~6 commands dropped
        {
            "bus": {"rule": [{"message": "ThrustCmd", "drop_rate": 0.03}]},
            "rig": {"gauge": [{"gauge": "thrust", "bias_MPa": 0.2}]},
        },
    )
    runs = [
        run_scenario(scenario, RunOptions(out=tmp_path / f"r{i}", seed=7, record_rrd=False))
        for i in range(2)
    ]
    first, second = (_payloads(r.folder) for r in runs)
    heartbeats = {DB.frame_id(n) for n in DB.names if n.startswith(("Heartbeat_", "Status_"))}
    for fid in set(first) | set(second):
        if fid not in heartbeats:  # heartbeats and status repeats follow the wall clock
            assert first[fid] == second[fid], DB.message_by_id(fid).name
    other = run_scenario(scenario, RunOptions(out=tmp_path / "r3", seed=8, record_rrd=False))
    assert _payloads(other.folder)[DB.frame_id("RigFeedback")] != first[DB.frame_id("RigFeedback")]


# a sync or command this far off is not "the same latency" (on a quiet machine every step is
# within about 2 ms of the median)
LATENCY_BAND_MS = 5.0
MEMORY_STEPS = 12  # how long the closed loop remembers such a step (about 1 s)


@pytest.mark.slow
def test_lockstep_and_realtime_agree_within_encoder_counts(tmp_path: Path) -> None:
    """Realtime applies each command when it arrives (a few ms after the sync); lockstep given the
    same latency must then give the same positions, to a few counts of 0.005 mm.

    "The same latency" is checked on the realtime run's own record: once settled, a step is
    compared only if neither it nor the ``MEMORY_STEPS`` before it had a sync or a command more
    than ``LATENCY_BAND_MS`` off (a loaded machine delays some; on a quiet one every step is)."""
    scenario = replace(load_scenario("exp1"), duration_s=8.0)
    rt = realtime.missing_privilege() is None  # under --rt where granted: it must not skip
    real = run_scenario(
        scenario,
        RunOptions(
            out=tmp_path / "real",
            mode="realtime",
            record_rrd=False,
            controller="lugre-tuned",
            rt=rt,
        ),
    )
    if real.outcome == "error":  # the bench itself says its realtime run is invalid
        assert not rt, f"under --rt the realtime reference is invalid: {real.summary['reasons']}"
        pytest.skip(f"no realtime reference on this machine now: {real.summary['reasons']}")
    latency_s = real.summary["timing"]["command_latency_ms"]["p50"] * 1e-3
    lock = run_scenario(
        scenario,
        RunOptions(
            out=tmp_path / "lock",
            record_rrd=False,
            controller="lugre-tuned",
            command_latency_s=latency_s,
        ),
    )

    def positions(folder: Path) -> dict[int, float]:
        return {int(f["Step"]): float(f["EncoderPosition"]) for f in decoded(folder, "RigFeedback")}

    a, b = positions(lock.folder), positions(real.folder)
    common = sorted(set(a) & set(b))
    assert len(common) >= 95
    diffs = [abs(a[k] - b[k]) / 0.005 for k in common]  # in encoder counts
    # the feedback loop amplifies the latency's jitter while the error is large (start-up);
    # once settled (t >= 3 s) the two agree to a few counts
    series = np.load(real.folder / "series.npz")
    median_ms = real.summary["timing"]["command_latency_ms"]["p50"]
    disturbed = {
        int(k)
        for k, late_ms, jitter_ms in zip(
            series["step"], series["command_latency_ms"], series["sync_jitter_ms"], strict=True
        )
        if not (abs(late_ms - median_ms) <= LATENCY_BAND_MS and jitter_ms <= LATENCY_BAND_MS)
    }  # NaN (no command, no sync) counts as disturbed
    settled = [
        d
        for k, d in zip(common, diffs, strict=True)
        if k * 0.08 >= 3.0 and not disturbed & set(range(k - MEMORY_STEPS, k + 1))
    ]
    if len(settled) < 10:  # of 63 settled steps (0.8 s)
        assert not rt, f"under --rt the reference kept its latency on {len(settled)} steps"
        pytest.skip(f"the realtime reference kept its latency on {len(settled)} settled steps")
    assert sorted(diffs)[len(diffs) // 2] <= 1.0 + 1e-6, diffs
    assert max(settled) <= 4.0 + 1e-6, f"lockstep and realtime differ by {max(settled)} counts"
    assert real.summary["timing"]["sync_jitter_ms"]["n"] == 101
    assert real.summary["timing"]["command_latency_ms"]["p50"] is not None


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        (lambda t: t.replace("duration_s = 60.0", "duration_s = -5.0"), "duration_s"),
        (lambda t: t.replace("[start]", "[start]\nspeed = 1"), "start.speed"),
        (lambda t: t.split("[trajectory]")[0], "trajectory"),
    ],
)
def test_malformed_scenario_exits_2_naming_the_key(
    forks: CommandForks, tmp_path: Path, edit, named: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(
        edit((Path(__file__).parents[2] / "bench/scenario/builtin/exp1.toml").read_text())
    )
    proc = forks.bench("run", str(path), "--out", str(tmp_path / "never"))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert named in proc.stderr and "bad.toml" in proc.stderr
    assert not (tmp_path / "never").exists()


def test_usage_errors_exit_2_and_scenarios_are_listed(forks: CommandForks) -> None:
    proc = forks.bench("run", "exp1", "--mode", "fast")
    assert proc.returncode == 2 and "lockstep" in proc.stderr
    proc = forks.bench("run", "exp1", "--controller", "magic")
    assert proc.returncode == 2 and "module:Class" in proc.stderr
    listed = forks.bench("scenarios")
    assert listed.returncode == 0
    shipped = sorted(
        p.stem for p in (support.REPO / "bench" / "scenario" / "builtin").glob("*.toml")
    )
    assert {"exp1", "exp2", "sim1", "sim2", "sim3"} <= set(shipped)  # the paper's five at least
    assert [line.split()[0] for line in listed.stdout.splitlines()] == shipped


@pytest.mark.slow
def test_ctrl_c_stops_the_run_cleanly_and_still_writes_everything(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # started as a script's background job starts it, SIGINT ignored: the bench still stops
    bench, _ = support.realtime_run_under_way(out, sigint_ignored=True)
    try:
        bench.send_signal(signal.SIGINT)
        stdout, stderr = bench.communicate(timeout=60)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.communicate()
    assert bench.returncode == 3, stdout + stderr  # the run is invalid, not the DUT's fault
    summary = support.summary(out)
    assert summary["interrupted"] is True and summary["outcome"] == "error"
    assert any("interrupted by the user" in f for f in summary["reasons"])
    assert all(p["exit_code"] is not None for p in summary["processes"].values())
    support.rrd_verifies(out)
    assert support.log_reads(out) > 100


def test_bench_starts_one_part_alone(forks: CommandForks) -> None:
    for part, words in (("rig", "--start-position-mm"), ("controller", "--law")):
        proc = forks.bench(part, "--help")
        assert proc.returncode == 0 and words in proc.stdout, proc.stderr
