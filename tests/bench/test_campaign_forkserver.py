"""The fork server of a campaign's LocalCluster workers: it starts with the command, the workers
are its forks, and nothing of it is left once the command has ended, a refused one too."""

from __future__ import annotations

import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from tests.bench.campaign_support import scenario_toml
from tests.support import REPO, env

pytestmark = pytest.mark.slow  # a LocalCluster


def _marked(mark: str) -> list[int]:
    """The processes whose environment carries ``BENCH_TEST_MARK=mark`` (this test's own)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                environ = (entry / "environ").read_bytes().split(b"\0")
            except OSError:
                continue
            if f"BENCH_TEST_MARK={mark}".encode() in environ:
                found.append(int(entry.name))
    return found


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _ppid(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1


def _gone(mark: str, within_s: float = 60.0) -> list[int]:
    """The marked processes still there after at most ``within_s`` (a liveness bound)."""
    deadline = time.monotonic() + within_s
    while (left := _marked(mark)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def _bench(args: list[str], mark: str, cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "bench", *args],
        env={**env(), "BENCH_TEST_MARK": mark},
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_the_workers_are_forks_of_the_fork_server_and_all_end_with_the_campaign(
    tmp_path: Path,
) -> None:
    (tmp_path / "long.toml").write_text(scenario_toml("long", duration_s=120.0))
    path = tmp_path / "c.toml"
    path.write_text(
        'name = "c"\nscenarios = ["long.toml"]\ncontrollers = ["pid"]\nseeds = [1, 2]\n'
        'rrd = "none"\n'
    )
    mark = uuid.uuid4().hex
    campaign = _bench(
        ["campaign", str(path), "--out", str(tmp_path / "out"), "--workers", "2"], mark, REPO
    )
    try:
        deadline = time.monotonic() + 240
        hosts: list[int] = []
        while len(hosts) < 2 and time.monotonic() < deadline and campaign.poll() is None:
            hosts = [p for p in _marked(mark) if "bench.campaign.host" in _cmdline(p)]
            time.sleep(0.1)
        assert len(hosts) == 2, "no warm host started"
        workers = {_ppid(h) for h in hosts}
        servers = {_ppid(w) for w in workers}
        assert len(workers) == 2 and len(servers) == 1, (workers, servers)
        (server,) = servers
        assert "multiprocessing.forkserver" in _cmdline(server)
        assert _ppid(server) == campaign.pid  # started by the command itself
        out, err = campaign.communicate(timeout=400)
    finally:
        if campaign.poll() is None:
            campaign.kill()
            campaign.wait()
    assert campaign.returncode == 0, out + err
    assert "2 cells: 2 pass" in out
    assert not _gone(mark), [(p, _cmdline(p)) for p in _marked(mark)]


def test_a_refused_campaign_leaves_no_process_behind(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\nscenarios = ["exp1"]\ncontrollers = ["nosuch"]\n')
    mark = uuid.uuid4().hex
    refused = _bench(["campaign", str(path), "--out", str(tmp_path / "out")], mark, tmp_path)
    out, err = refused.communicate(timeout=120)
    assert refused.returncode == 2, out + err
    assert err.strip().startswith(f"bench: error: {path}:3: controllers[0]: 'nosuch' is not")
    assert not _gone(mark), [(p, _cmdline(p)) for p in _marked(mark)]
    assert not (tmp_path / "out" / "results.csv").exists()
