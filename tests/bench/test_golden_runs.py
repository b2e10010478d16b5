"""Every built-in scenario, run as its users run it, gives the run it gave when its golden was made.

``bench run NAME --bus virtual`` (lockstep, in this process: deterministic) for each built-in
scenario; what is compared is what must not change when the code is reorganised: the outcome and
its reasons, the metrics, the step and frame counts, and one SHA-256 per sender over its frames
(identifier and payload, in the order it sent them). What legitimately varies is left out:
timestamps, wall and CPU times, the realtime factor, paths, the bus channel, versions, the commit.

Regenerate (only when a change of behaviour is meant): ``python -m tests.bench.test_golden_runs``.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from bench.pytest_plugin import read_frames
from protocol import codec
from tests.support import REPO, env

GOLDEN = Path(__file__).with_name("golden") / "runs.json"
SCENARIOS = sorted(p.stem for p in (REPO / "bench" / "scenario" / "builtin").glob("*.toml"))

#: summary.json keys that say what the run was and what the bench measured (not when or where).
KEPT = ("scenario", "controller", "rig", "mode", "seed", "period_s", "duration_s", "steps")


def fingerprint(folder: Path) -> dict[str, Any]:
    """What of a run folder must not change: the outcome, metrics, counts, per-sender digests."""
    summary = json.loads((folder / "summary.json").read_text())
    db = codec.load()
    sender = {db.frame_id(n): db.message(n).senders[0] for n in db.names}
    digests: dict[str, Any] = {}
    for msg in read_frames(folder):
        name = sender.get(msg.arbitration_id, "unknown")
        digests.setdefault(name, hashlib.sha256())
        digests[name].update(msg.arbitration_id.to_bytes(4, "big") + bytes(msg.data))
    return {
        **{key: summary[key] for key in KEPT},
        "outcome": summary["outcome"],
        "reasons": summary.get("reasons"),
        "metrics": {
            k: v
            for k, v in summary["metrics"].items()
            if k not in ("command_latency_ms_p99", "sync_jitter_ms_max")
        },
        "frames": {k: summary["frames"][k] for k in ("sent", "received", "logged", "by_message")},
        "streams": {name: h.hexdigest() for name, h in sorted(digests.items())},
    }


def run(name: str, out: Path) -> dict[str, Any]:
    """``bench run NAME --bus virtual`` into ``out``, its fingerprint."""
    cmd = [sys.executable, "-m", "bench", "run", name, "--bus", "virtual", "--out", str(out)]
    cmd += ["--no-rrd", "--no-report", "--quiet"]
    proc = subprocess.run(cmd, env=env(), cwd=REPO, capture_output=True, timeout=600)
    assert proc.returncode in (0, 1), proc.stderr.decode()
    return fingerprint(out)


@pytest.mark.parametrize("name", SCENARIOS)
def test_a_builtin_scenario_runs_as_it_ran_when_the_golden_was_taken(
    tmp_path: Path, name: str
) -> None:
    golden = json.loads(GOLDEN.read_text())
    assert run(name, tmp_path / name) == golden[name]


def test_the_golden_covers_every_builtin_scenario() -> None:
    assert sorted(json.loads(GOLDEN.read_text())) == SCENARIOS


def test_the_fingerprint_sees_a_changed_frame(tmp_path: Path) -> None:
    """A single payload byte changed in ``can.log`` changes its sender's digest and no other."""
    folder = tmp_path / "run"
    before = run("exp1", folder)
    log = folder / "can.log"
    lines = log.read_text().splitlines(keepends=True)
    i = next(i for i, line in enumerate(lines) if " 020#" in line)  # a ThrustCmd (Controller)
    head, _, data = lines[i].partition("#")
    flipped = ("1" if data[0] != "1" else "2") + data[1:]
    lines[i] = f"{head}#{flipped}"
    log.write_text("".join(lines))
    after = fingerprint(folder)
    changed = {k for k in before["streams"] if before["streams"][k] != after["streams"][k]}
    assert changed == {"Controller"}


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        taken = {name: run(name, Path(tmp) / name) for name in SCENARIOS}
    GOLDEN.write_text(json.dumps(taken, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN.relative_to(REPO)}: {', '.join(SCENARIOS)}")
