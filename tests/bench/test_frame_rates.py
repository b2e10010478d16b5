"""``bench run --diag-every N`` end to end on the virtual bus: the run passes, the control frames
come every step and the diagnostics, the truth and the heartbeats on every N-th (docs/hil.md
"Frame rates"), counted in the run's own can.log."""

from __future__ import annotations

import collections
import json
from pathlib import Path

import can

from protocol import codec
from tests.bench.campaign_support import bench, scenario_toml

DURATION_S = 4.0  # steps 0..50 at 80 ms


def _run(tmp_path: Path, every: int) -> tuple[dict, collections.Counter[str], int]:
    scenario = tmp_path / "short.toml"
    scenario.write_text(scenario_toml("short", duration_s=DURATION_S))
    out = tmp_path / f"every{every}"
    done = bench(
        "run", str(scenario), "--controller", "lugre-tuned", "--bus", "virtual",
        "--diag-every", str(every),
        "--out", str(out), "--no-rrd", "--quiet", "--no-report",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    db = codec.load()
    counts: collections.Counter[str] = collections.Counter()
    run_steps = set()
    for msg in can.LogReader(str(out / "can.log")):
        name = db.message_by_id(msg.arbitration_id).name
        counts[name] += 1
        if name == "BenchSync":
            sig = db.decode(msg.arbitration_id, msg.data).signals
            if sig["SyncCommand"] != "Stop":
                run_steps.add(int(sig["Step"]))
    summary = json.loads((out / "summary.json").read_text())
    assert run_steps == set(range(len(run_steps)))
    return summary, counts, len(run_steps)


def test_diag_every_5_passes_with_a_fifth_of_the_diagnostics_and_truth(tmp_path: Path) -> None:
    summary1, every1, steps = _run(tmp_path, 1)
    summary5, every5, steps5 = _run(tmp_path, 5)
    assert summary1["outcome"] == summary5["outcome"] == "pass"
    assert steps == steps5 == round(DURATION_S / 0.08) + 1
    sampled = len(range(0, steps, 5))
    assert every1["ControllerDiag"] == 6 * steps and every1["RigTruth"] == 3 * steps
    assert every5["ControllerDiag"] == 6 * sampled and every5["RigTruth"] == 3 * sampled
    for name in ("ThrustCmd", "RigFeedback", "RigPressures", "LoadCmd", "BenchSync"):
        assert every5[name] == every1[name], name  # the control frames: every step, both runs
    for name in ("Heartbeat_Bench", "Heartbeat_Rig", "Heartbeat_Controller"):
        # every 5th step, and a few outside the steps (start-up, a change of state, the stop)
        assert sampled <= every5[name] <= sampled + 8 < every1[name], name
    assert summary5["metrics"]["final_error_mm"] == summary1["metrics"]["final_error_mm"]


def test_a_bad_diag_every_is_one_line_naming_it_and_exit_2(tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(scenario_toml("short"))
    for bad in ("0", "1001", "2.5", "x"):
        done = bench("run", str(scenario), "--diag-every", bad, "--out", str(tmp_path / "r"))
        assert done.returncode == 2, (bad, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and "--diag-every" in lines[0] and "[1, 1000]" in lines[0], lines
        assert "Traceback" not in done.stderr
