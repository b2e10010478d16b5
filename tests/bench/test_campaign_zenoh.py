"""Zenoh cells: each run of a campaign on a channel of its own, three processes each."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.bench.campaign_support import bench, scenario_toml

pytestmark = pytest.mark.slow  # a LocalCluster, three processes a cell


def test_zenoh_cells_run_side_by_side_on_their_own_channels(tmp_path: Path) -> None:
    (tmp_path / "tiny.toml").write_text(scenario_toml("tiny"))
    path = tmp_path / "z.toml"
    path.write_text(
        'name = "z"\nscenarios = ["tiny.toml"]\ncontrollers = ["pid", "lugre-tuned"]\n'
        'bus = "zenoh"\nrrd = false\ncell_timeout_s = 300\n'
    )
    out = tmp_path / "out"
    done = bench("campaign", str(path), "--out", str(out), "--workers", "2")
    assert done.returncode == 0, done.stdout + done.stderr
    summaries = [json.loads(p.read_text()) for p in sorted(out.glob("runs/*/summary.json"))]
    assert len(summaries) == 2
    channels = {s["bus"].split("?")[0] for s in summaries}
    assert len(channels) == 2 and all(c.startswith("zenoh:campaign-") for c in channels)
    # three OS processes per run: the nodes' own logs are in the returned folders
    for folder in out.glob("runs/*/"):
        assert (folder / "rig.log").is_file() and (folder / "controller.log").is_file()
