"""A campaign's ``rt = true``: every cell under the realtime profile (as ``bench run --rt``),
refused in one line (exit 2) where the privilege is missing or the mode is lockstep."""

from __future__ import annotations

import json
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.campaign.cells import expand
from bench.campaign.file import parse_campaign
from protocol import realtime
from protocol.errors import ConfigError
from tests import support
from tests.bench.campaign_support import bench, scenario_toml

PRIVILEGED = realtime.missing_privilege() is None
SETPRIV = shutil.which("setpriv")


def _campaign(folder: Path, extra: str, mode: str = "realtime") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tiny.toml").write_text(scenario_toml("tiny", duration_s=1.6))
    path = folder / "rt.toml"
    path.write_text(
        f'name = "rt"\nscenarios = ["tiny.toml"]\ncontrollers = ["pid"]\nseeds = [1]\n'
        f'mode = "{mode}"\nbus = "zenoh"\nrrd = "none"\ncell_timeout_s = 300\n{extra}'
    )
    return path


def test_rt_is_a_bool_for_realtime_campaigns_and_named_by_its_line(tmp_path: Path) -> None:
    path = _campaign(tmp_path, "rt = 1\n")
    with pytest.raises(ConfigError, match=r"rt\.toml:9: rt: 1 must be true or false"):
        parse_campaign(path.read_text(), str(path))
    lockstep = _campaign(tmp_path, "rt = true\n", mode="lockstep")
    with pytest.raises(ConfigError, match=r':9: rt: the realtime profile is for mode = "realtime"'):
        parse_campaign(lockstep.read_text(), str(lockstep))
    plain = parse_campaign(_campaign(tmp_path, "").read_text(), str(path))
    assert plain.rt is False


@pytest.mark.skipif(not PRIVILEGED, reason=f"{realtime.missing_privilege()}")
def test_rt_puts_every_cell_under_the_profile_and_changes_its_fingerprint(
    tmp_path: Path,
) -> None:
    path = _campaign(tmp_path, "rt = true\n")
    with_rt = expand(parse_campaign(path.read_text(), str(path)))
    without = expand(parse_campaign(_campaign(tmp_path / "b", "").read_text(), str(path)))
    assert [c.scenario.rt for c in with_rt] == [True]
    assert [c.scenario.rt for c in without] == [False]
    assert "[realtime]" in with_rt[0].scenario.to_toml()  # what the cell's run reads
    assert with_rt[0].fingerprint != without[0].fingerprint  # --resume reruns such a cell


def _unprivileged() -> None:
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))


@pytest.mark.skipif(SETPRIV is None, reason="needs setpriv (util-linux) to drop CAP_SYS_NICE")
def test_rt_without_the_privilege_is_one_line_and_exit_2(tmp_path: Path) -> None:
    path = _campaign(tmp_path, "rt = true\n")
    out = tmp_path / "out"
    assert SETPRIV is not None
    done = subprocess.run(
        [SETPRIV, "--inh-caps=-all", "--bounding-set=-sys_nice", sys.executable, "-m", "bench",
         "campaign", str(path), "--out", str(out), "--workers", "1"],
        capture_output=True, text=True, env=support.env(), cwd=support.REPO, timeout=120,
        stdin=subprocess.DEVNULL, preexec_fn=_unprivileged, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "rt.toml:9: rt: --rt: not permitted to use SCHED_FIFO priority 60" in lines[0]
    assert "no CAP_SYS_NICE" in lines[0] and "Traceback" not in done.stderr
    assert not (out / "results.parquet").exists()  # no cell ran


@pytest.mark.slow
@pytest.mark.skipif(not PRIVILEGED, reason=f"{realtime.missing_privilege()}")
def test_a_cell_of_an_rt_campaign_runs_under_the_profile(tmp_path: Path) -> None:
    path = _campaign(tmp_path, "rt = true\n")
    out = tmp_path / "out"
    done = bench("campaign", str(path), "--out", str(out), "--workers", "1")
    assert done.returncode in (0, 1), done.stdout + done.stderr  # judged cells: valid runs
    summaries = list((out / "runs").glob("*/summary.json"))
    assert len(summaries) == 1, done.stdout
    timing = json.loads(summaries[0].read_text())["timing"]
    policy = timing["policy"]
    for party, priority in (
        ("bench", realtime.BENCH_PRIORITY),
        ("rig", realtime.RIG_PRIORITY),
        ("controller", realtime.CONTROLLER_PRIORITY),
    ):
        assert policy[party]["policy"] == "SCHED_FIFO", policy
        assert policy[party]["priority"] == priority, policy
    assert timing["gc"] is not None  # the collector paced between steps, as under --rt
