"""A 2 x 2 x 2 x 2 campaign end to end: on a LocalCluster, resumed, and (its first scenario's
eight cells) on a scheduler and two workers started as separate processes with one worker
SIGKILLed (by pid) in the middle of a cell.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.bench.campaign_support import bench, write_matrix_campaign
from tests.support import REPO, env

# slow: 16 + 1 + 8 cells, each a bench run; one xdist worker, so the matrix runs once
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("campaign_matrix")]

METRICS = ("final_error_mm", "max_error_mm", "peak_thrust_kN", "final_position_mm")


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("campaign")
    path = write_matrix_campaign(folder)
    out = folder / "out"
    done = bench("campaign", str(path), "--out", str(out), "--workers", "2")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "16 cells: 16 pass" in done.stdout
    return path, out


def _table(out: Path) -> dict[str, dict]:
    return {row["cell"]: row for row in pq.read_table(out / "results.parquet").to_pylist()}


def test_local_cluster_gives_16_rows_junit_and_report(local: tuple[Path, Path]) -> None:
    _, out = local
    rows = _table(out)
    assert len(rows) == 16
    assert {(r["scenario"], r["controller"], r["seed"], r["perturb"]) for r in rows.values()} == {
        (s, c, seed, p)
        for s in ("tiny_a", "tiny_b")
        for c in ("pid", "lugre-tuned")
        for seed in (1, 2)
        for p in ("nominal", "soft-friction")
    }
    for cell, row in rows.items():
        assert row["outcome"] == "pass" and row["exit_code"] == 0 and row["attempts"] == 1
        expected = 0.5 if row["perturb"] == "soft-friction" else 1.0
        assert row["factor.friction.sigma2_N_s_per_m"] == expected
        summary = json.loads((out / row["run_folder"] / "summary.json").read_text())
        assert summary["scenario"] == row["scenario"] and summary["seed"] == row["seed"]
        assert summary["metrics"]["final_error_mm"] == row["final_error_mm"]
        assert (out / "runs" / cell / "can.log").stat().st_size > 0
    # the plant really changed: softer viscous friction moves the lugre-tuned runs
    assert (
        rows["tiny_a__lugre-tuned__soft-friction__seed1"]["final_error_mm"]
        != rows["tiny_a__lugre-tuned__nominal__seed1"]["final_error_mm"]
    )
    rig = (out / "runs" / "tiny_a__pid__soft-friction__seed1" / "rig.toml").read_text()
    assert "sigma2_N_s_per_m = 25000000.0" in rig
    suite = ET.parse(out / "junit.xml").getroot().find("testsuite")
    assert suite is not None and suite.get("tests") == "16" and suite.get("failures") == "0"
    assert len(suite.findall("testcase")) == 16
    report = (out / "report.html").read_text()
    assert "Pass rate" in report and report.count("2/2 100%") == 8
    # every cell passed: no worst runs, no single-run reports made; each cell links its summary
    assert "Worst runs" not in report
    assert len(re.findall(r'href="runs/[^"]+/summary\.json"', report)) == 16
    assert not list(out.glob("runs/*/report.html"))
    svgs = sorted((out / "figures").glob("*.svg"))
    assert {p.stem for p in svgs} >= {"final_error_mm", "max_error_mm"}
    for drawing in svgs:  # a box per controller and perturbation in each scenario's panel
        root = ET.fromstring(drawing.read_text())
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
        assert len(root.findall("{http://www.w3.org/2000/svg}rect")) == 1 + 2 * (1 + 2 * 2)
        assert f'src="figures/{drawing.name}"' in report
    assert not list((out / "figures").glob("*.png"))
    assert len((out / "results.csv").read_text().splitlines()) == 17


def test_resume_runs_only_cells_that_are_not_complete(local: tuple[Path, Path]) -> None:
    path, out = local
    before = _table(out)
    (out / "runs" / "tiny_b__pid__nominal__seed2" / "summary.json").unlink()
    done = bench("campaign", str(path), "--out", str(out), "--workers", "1", "--resume")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "(15 complete in --out, not run again)" in done.stdout
    info = json.loads((out / "campaign.json").read_text())
    assert (info["ran"], info["resumed"]) == (1, 15)
    after = _table(out)
    assert after.keys() == before.keys()
    for cell in before:
        assert after[cell]["final_error_mm"] == before[cell]["final_error_mm"]
    assert (out / "runs" / "tiny_b__pid__nominal__seed2" / "summary.json").is_file()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError, IndexError):
                stat = (entry / "stat").read_text()
                if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
    return found


def _cmdline(pid: int) -> str:
    try:
        return (Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")).decode()
    except OSError:
        return ""


def _worker_address(log: Path) -> str:
    """The address a ``dask worker`` says it started at."""
    match = re.search(r"Start worker at:\s+(tcp://\S+)", log.read_text(errors="replace"))
    assert match, log.read_text(errors="replace")
    return match.group(1)


def _cell_of(scratch: Path) -> str:
    """The cell id (its first 40 characters) of a cell's scratch folder on its worker."""
    return scratch.name.removeprefix("bench-cell-").rsplit("-", 1)[0]


def _until_listening(port: str, proc: subprocess.Popen[bytes]) -> None:
    """Until the scheduler accepts connections on ``port`` (liveness bound only)."""
    deadline = time.monotonic() + 60
    while True:
        with socket.socket() as s, contextlib.suppress(OSError):
            s.connect(("127.0.0.1", int(port)))
            return
        assert proc.poll() is None and time.monotonic() < deadline, "the scheduler never listened"
        time.sleep(0.05)


@contextlib.contextmanager
def _processes(*cmds: list[str], logs: Path) -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for i, cmd in enumerate(cmds):
            log = (logs / f"proc{i}.log").open("wb")
            procs.append(
                subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env(), cwd=REPO)
            )
            if "--port" in cmd:
                _until_listening(cmd[cmd.index("--port") + 1], procs[-1])
        yield procs
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _running(scratch: Path) -> bool:
    """The cell of this scratch folder is in its run (its host has said so in the cell's log)."""
    with contextlib.suppress(OSError):
        return "bench: running" in (scratch / "campaign-cell.log").read_text(errors="replace")
    return False


def _cells_started(folder: Path, campaign: subprocess.Popen[bytes], n: int) -> list[Path]:
    """The scratch folders of the first ``n`` cells the worker whose ``--local-directory`` is
    ``folder`` starts, as soon as the ``n``-th is running, so that the worker has sent its start
    to the scheduler (fewer if the campaign ends or 240 s pass first)."""
    seen: list[Path] = []
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and campaign.poll() is None:
        for path in folder.rglob("bench-cell-*"):
            if path not in seen:
                seen.append(path)
        if len(seen) >= n and (_running(seen[n - 1]) or not seen[n - 1].exists()):
            break  # running (or already over: then as soon as possible)
        time.sleep(0.02)
    return seen[:n]


def _hosts(worker: subprocess.Popen[bytes]) -> list[int]:
    """The warm cell hosts the worker started."""
    return [pid for pid in _children(worker.pid) if "bench.campaign.host" in _cmdline(pid)]


def _kill_in_cell(
    worker: subprocess.Popen[bytes],
    folder: Path,
    campaign: subprocess.Popen[bytes],
    n: int,
    timeout_s: float,
) -> tuple[str, list[Path], list[int]]:
    """SIGKILL ``worker`` while it runs its ``n``-th cell: the campaign's output once it ended,
    the scratch folders of the cells it had started, and its host processes, read before the
    kill. The campaign is killed if it is still running when this returns."""
    try:
        seen = _cells_started(folder, campaign, n)
        assert len(seen) == n, f"the worker never ran {n} cell(s)"
        hosts = _hosts(worker)
        os.kill(worker.pid, signal.SIGKILL)  # mid-cell: its host is running the cell
        worker.wait(timeout=30)
        output, _ = campaign.communicate(timeout=timeout_s)
    finally:
        if campaign.poll() is None:
            campaign.kill()
            campaign.wait()
    return output.decode(errors="replace"), seen, hosts


def test_scheduler_and_workers_as_processes_survive_a_killed_worker(
    local: tuple[Path, Path], tmp_path: Path
) -> None:
    matrix, local_out = local
    # the first scenario's half of the matrix, beside it: enough cells that each worker runs two
    path = matrix.with_name("half.toml")
    path.write_text(
        matrix.read_text()
        .replace('name = "matrix"', 'name = "half"')
        .replace('scenarios = ["tiny_a.toml", "tiny_b.toml"]', 'scenarios = ["tiny_a.toml"]')
    )
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "dask"]
    worker = [
        *dask,
        "worker",
        address,
        "--nthreads",
        "1",
        "--no-dashboard",
        "--no-nanny",
        "--host",
        "127.0.0.1",
    ]
    with _processes(
        [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        [*worker, "--name", "w1", "--local-directory", str(tmp_path / "w1")],
        [*worker, "--name", "w2", "--local-directory", str(tmp_path / "w2")],
        logs=tmp_path,
    ) as (_, victim, _survivor):
        out = tmp_path / "out"
        campaign = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bench",
                "campaign",
                str(path),
                "--out",
                str(out),
                "--scheduler",
                address,
                "--workers",
                "2",
                "--quiet",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env(),
            cwd=REPO,
        )
        # during its second cell
        text, started, hosts = _kill_in_cell(victim, tmp_path / "w1", campaign, 2, 400)
        killed_cell = _cell_of(started[1])
        assert campaign.returncode == 0, text
        assert "8 cells: 8 pass" in text
        # the killed worker's warm host, mid-cell, died with it (no orphan run)
        assert hosts
        deadline = time.monotonic() + 30
        while any(Path(f"/proc/{p}").exists() for p in hosts) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(Path(f"/proc/{p}").exists() for p in hosts)
    rows = _table(out)
    assert sorted(rows) == sorted(c for c in _table(local_out) if c.startswith("tiny_a__"))
    assert {r["outcome"] for r in rows.values()} == {"pass"}
    # the cell the worker died in ran again, on the other worker; the cells the victim had
    # finished and the client had fetched before it died were not run again
    victim_address = _worker_address(tmp_path / "proc1.log")
    (killed,) = [r for r in rows.values() if r["cell"].startswith(killed_cell)]
    assert killed["attempts"] == 2, {c: r["attempts"] for c, r in rows.items()}
    assert killed["worker"] != victim_address
    assert {r["attempts"] for r in rows.values()} <= {1, 2}
    assert all(r["attempts"] == 1 for r in rows.values() if r["worker"] == victim_address)
    assert len(ET.parse(out / "junit.xml").getroot().findall("testsuite/testcase")) == 8
    assert (out / "report.html").is_file()
    # the same cells give the same results on either cluster (lockstep is deterministic)
    local_rows = _table(local_out)
    for cell, row in rows.items():
        for metric in METRICS:
            assert row[metric] == local_rows[cell][metric], (cell, metric)


def test_cells_with_no_worker_left_become_errors_after_worker_wait_s(
    local: tuple[Path, Path], tmp_path: Path
) -> None:
    matrix, _ = local
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "dask"]
    scheduler = [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"]
    worker = [*dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--no-nanny"]
    worker += ["--host", "127.0.0.1", "--local-directory", str(tmp_path / "w")]
    run = [sys.executable, "-m", "bench", "campaign", str(matrix), "--scheduler", address]
    run += ["--workers", "1", "--quiet", "--worker-wait-s"]
    with _processes(scheduler, logs=tmp_path):
        # no worker at all: the start gives up after --worker-wait-s, exit 3, nothing written
        done = subprocess.run(
            [*run, "2", "--out", str(tmp_path / "none")],
            capture_output=True,
            env=env(),
            cwd=REPO,
            timeout=120,
        )
        assert done.returncode == 3, done.stderr
        said = f"the Dask cluster at {address} has fewer than 1 worker(s) after 2 s"
        assert done.stderr.decode().strip().endswith(f"{said} (--worker-wait-s)")
        assert not (tmp_path / "none" / "results.parquet").exists()
        # the only worker dies in its first cell and never comes back: every cell left is an
        # error saying why, the campaign still writes its tables, exit 3
        (tmp_path / "worker").mkdir()
        with _processes(worker, logs=tmp_path / "worker") as (victim,):
            out = tmp_path / "out"
            campaign = subprocess.Popen(
                [*run, "3", "--out", str(out)],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                env=env(),
                cwd=REPO,
            )
            text, _, _ = _kill_in_cell(victim, tmp_path / "w", campaign, 1, 300)
    assert campaign.returncode == 3, text
    rows = _table(out)
    assert len(rows) == 16
    reason = "could not run: no Dask worker was connected for 3 s (--worker-wait-s)"
    errors = [r for r in rows.values() if r["outcome"] == "error"]
    assert errors and all(r["reasons"] == reason for r in errors), [r["reasons"] for r in errors]
    assert {r["outcome"] for r in rows.values()} <= {"pass", "error"}
