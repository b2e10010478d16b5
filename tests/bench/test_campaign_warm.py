"""Warm cells, evidence on demand, one campaign per folder, and a cluster nobody else can use.

Real LocalClusters, real warm host processes; ``bench run`` and ``bench record`` as the commands
a user types.
"""

from __future__ import annotations

import json
import os
import pwd
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import pytest

from bench.campaign.cells import expand
from bench.campaign.command import LOCK_FILE, folder_lock
from bench.campaign.file import load_campaign
from protocol.errors import ConfigError
from tests.bench.campaign_support import bench, scenario_toml
from tests.support import REPO, env

pytestmark = pytest.mark.slow  # LocalClusters and warm hosts

EXAMPLE = REPO / "examples" / "campaigns" / "paper-matrix.toml"


def _streams(can_log: Path) -> dict[str, list[str]]:
    """The frames of a candump log per arbitration id (each id has one sender), in order, with
    their time stamps (lockstep: the simulated time)."""
    out: dict[str, list[str]] = defaultdict(list)
    for line in can_log.read_text().splitlines():
        stamp, _channel, frame, *flags = line.split()
        out[frame.split("#", 1)[0]].append(" ".join([stamp, frame, *flags]))
    return dict(out)


def _campaign(folder: Path, text: str) -> Path:
    (folder / "tiny.toml").write_text(scenario_toml("tiny", duration_s=4.0, load_kN=100.0))
    path = folder / "warm.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_a_warm_cell_sends_and_measures_what_bench_run_does(tmp_path: Path) -> None:
    path = _campaign(
        tmp_path,
        """\
        name = "warm"
        scenarios = ["tiny.toml"]
        controllers = ["pid", "lugre-tuned"]
        seeds = [3]
        rrd = "none"
        [[perturb]]
        name = "nominal"
        [[perturb]]
        name = "soft"
        "friction.sigma2_N_s_per_m" = 0.5
        """,
    )
    out = tmp_path / "out"
    done = bench("campaign", str(path), "--out", str(out), "--workers", "1", "--quiet")
    assert done.returncode == 0, done.stdout + done.stderr
    records = [json.loads(p.read_text()) for p in sorted(out.glob("runs/*/cell.json"))]
    assert len(records) == 4
    # one warm host ran the four cells, one after the other
    assert len({r["pid"] for r in records}) == 1, [r["pid"] for r in records]
    for record in records:
        cell = out / "runs" / record["cell"]
        summary = json.loads((cell / "summary.json").read_text())
        assert summary["node_runner"] == "switchboard"
        assert summary["folder"] == str(cell.resolve())  # where it is on the client
        assert summary["campaign"]["version"] == record["row"]["version"]
        assert "run.rrd" not in summary["files"]
        alone = tmp_path / f"alone-{record['cell']}"
        # the same cell as a user runs it: its resolved scenario, controller and seed
        ran = bench(
            "run",
            str(cell / "scenario.toml"),
            "--controller",
            summary["controller"],
            "--seed",
            str(summary["seed"]),
            "--out",
            str(alone),
            "--no-rrd",
            "--no-report",
            "--quiet",
        )
        assert ran.returncode == 0, ran.stdout + ran.stderr
        again = json.loads((alone / "summary.json").read_text())
        assert _streams(cell / "can.log") == _streams(alone / "can.log"), record["cell"]
        assert (cell / "can.log").read_bytes() == (alone / "can.log").read_bytes()
        assert summary["metrics"] == again["metrics"]
        assert (summary["outcome"], summary["reasons"]) == (again["outcome"], again["reasons"])
        assert (cell / "rig.toml").read_text() == (alone / "rig.toml").read_text()


def test_failed_cells_get_their_recording_and_report_rebuilt(tmp_path: Path) -> None:
    (tmp_path / "tiny.toml").write_text(scenario_toml("tiny"))
    (tmp_path / "tight.toml").write_text(scenario_toml("tight", final_error_mm_max=0.001))
    path = tmp_path / "c.toml"
    path.write_text(
        'name = "c"\nscenarios = ["tiny.toml", "tight.toml"]\ncontrollers = ["pid"]\n'
        'rrd = "failed"\n'
    )
    out = tmp_path / "out"
    done = bench("campaign", str(path), "--out", str(out), "--workers", "2", "--quiet")
    assert done.returncode == 1, done.stdout + done.stderr
    passed, failed = out / "runs/tiny__pid__nominal__seed0", out / "runs/tight__pid__nominal__seed0"
    # the cells ran without a recording; the failed one got it and its report afterwards (and
    # so did the passed one, here among the worst: there are only two)
    for folder in (passed, failed):
        assert "run.rrd" not in json.loads((folder / "summary.json").read_text())["files"]
    assert (failed / "run.rrd").stat().st_size > 0 and (failed / "report.html").is_file()
    info = json.loads((out / "campaign.json").read_text())
    assert info["evidence_problems"] == {}
    report = (out / "report.html").read_text()
    assert "Worst runs" in report  # something failed: the worst runs are listed
    assert 'href="runs/tight__pid__nominal__seed0/report.html"' in report
    verify = shutil.which("rerun")
    if verify is not None:
        checked = subprocess.run(
            [verify, "rrd", "verify", str(failed / "run.rrd")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert checked.returncode == 0, checked.stderr


def test_bench_record_rebuilds_a_recording_from_the_can_log(tmp_path: Path) -> None:
    run = tmp_path / "run"
    done = bench(
        "run", "exp1", "--out", str(run), "--no-rrd", "--no-report", "--quiet", timeout_s=200
    )
    assert done.returncode in (0, 1), done.stderr
    assert not (run / "run.rrd").exists()
    made = bench("record", str(run))
    assert made.returncode == 0, made.stderr
    assert made.stdout.strip() == f"recording: {run / 'run.rrd'}"
    assert (run / "run.rrd").stat().st_size > 10_000
    again = bench("record", str(run))
    assert again.returncode == 2
    assert (
        again.stderr.strip()
        == f"bench: error: {run / 'run.rrd'} exists; give --overwrite to replace it"
    )
    missing = bench("record", str(tmp_path))
    assert missing.returncode == 2
    assert (
        missing.stderr.strip()
        == f"bench: error: {tmp_path}: no can.log; not a run folder of the bench"
    )


def test_the_example_campaign_expands_to_the_16_paper_cells() -> None:
    campaign = load_campaign(EXAMPLE)
    cells = expand(campaign)
    assert campaign.rrd == "failed" and len(cells) == 16
    assert {(c.scenario.name, c.controller, c.perturb, c.seed) for c in cells} == {
        (s, c, p, seed)
        for s in ("exp1", "exp2")
        for c in ("lugre", "pid")
        for p in ("nominal", "half-viscous")
        for seed in (1, 2)
    }
    half = [c for c in cells if c.perturb == "half-viscous"]
    assert all(dict(c.factors) == {"friction.sigma2_N_s_per_m": 0.5} for c in half)


def test_a_second_campaign_into_a_live_folder_is_refused_and_a_dead_one_holds_nothing(
    tmp_path: Path,
) -> None:
    (tmp_path / "tiny.toml").write_text(scenario_toml("tiny"))
    path = tmp_path / "c.toml"
    path.write_text('name = "c"\nscenarios = ["tiny.toml"]\ncontrollers = ["pid"]\n')
    out = tmp_path / "out"
    out.mkdir()
    with folder_lock(out):  # a live campaign holds the folder
        done = bench("campaign", str(path), "--out", str(out), "--workers", "1", "--quiet")
        assert done.returncode == 2, done.stdout + done.stderr
        assert done.stderr.strip() == (
            f"bench: error: --out {out}: another campaign (pid {os.getpid()}) is writing to "
            "this folder; wait for it or give another --out"
        )
        assert not (out / "results.csv").exists()
        with pytest.raises(ConfigError):
            with folder_lock(out):
                pass
    # a campaign SIGKILLed while it held the lock leaves the file, not the lock
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys\nfrom bench.campaign.command import folder_lock\n"
         "from pathlib import Path\nwith folder_lock(Path(sys.argv[1])):\n"
         "    print('held', flush=True)\n    sys.stdin.read()\n", str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env(),
    )  # fmt: skip
    assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
    holder.kill()
    holder.wait()
    assert (out / LOCK_FILE).is_file()
    done = bench("campaign", str(path), "--out", str(out), "--workers", "1", "--quiet")
    assert done.returncode == 0, done.stdout + done.stderr


def _files(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folder`` but the lock (its holder's pid): its bytes and its mtime."""
    return {
        str(f.relative_to(folder)): (f.read_bytes(), f.stat().st_mtime_ns)
        for f in sorted(folder.rglob("*"))
        if f.is_file() and f.name != LOCK_FILE
    }


def test_resume_with_nothing_to_run_leaves_the_folder_as_it_is(tmp_path: Path) -> None:
    (tmp_path / "tiny.toml").write_text(scenario_toml("tiny"))
    path = tmp_path / "c.toml"
    path.write_text('name = "c"\nscenarios = ["tiny.toml"]\ncontrollers = ["pid"]\nrrd = false\n')
    out = tmp_path / "out"
    first = bench("campaign", str(path), "--out", str(out), "--workers", "1", "--quiet")
    assert first.returncode == 0, first.stderr
    report = (out / "report.html").read_text()
    assert "1 cells ran on LocalCluster in" in report
    assert "Worst runs" not in report  # every cell passed
    before = _files(out)
    again = bench("campaign", str(path), "--out", str(out), "--resume", "--quiet")
    assert again.returncode == 0, again.stderr
    assert "(1 complete in --out, not run again)" in again.stdout
    assert _files(out) == before  # not a byte, not a time stamp changed
    # without its report the folder gets one, which says that nothing ran now and what did
    (out / "report.html").unlink()
    for _ in range(2):  # and says it again when resumed once more
        again = bench("campaign", str(path), "--out", str(out), "--resume", "--quiet")
        assert again.returncode == 0, again.stderr
        rewritten = (out / "report.html").read_text()
        assert "0 cells ran" not in rewritten
        found = re.search(r"No cell ran now: 1 were complete from an earlier run \(1 cells in "
                          r"([\d.]+) s\)\.", rewritten)  # fmt: skip
        assert found and float(found.group(1)) > 0, rewritten
        assert 'id="verdict"' in rewritten and "1 of 1 cells passed" in rewritten
        (out / "report.html").unlink()


# -- the cluster's security -------------------------------------------------------------------

INTRUDER = r"""
import json, os, socket, ssl, sys
from distributed import Client
from distributed.security import Security
cfg = json.loads(sys.argv[1])
own = Security.temporary()  # certificates of its own, not signed by the campaign's CA
os.setgid(cfg["gid"]); os.setuid(cfg["uid"])
out = {"uid": os.getuid()}
def attempt(name, **kw):
    try:
        with Client(cfg["address"], timeout=5, **kw) as c:
            c.submit(os.system, "touch " + cfg["marker"]).result(timeout=10)
        out[name] = "ran"
    except Exception as err:
        out[name] = "refused: " + type(err).__name__
attempt("own_certificates", security=own)
attempt("no_certificates")
host, port = cfg["address"].removeprefix("tls://").split(":")
ctx = ssl.create_default_context(); ctx.check_hostname = False; ctx.verify_mode = ssl.CERT_NONE
try:
    with socket.create_connection((host, int(port)), timeout=5) as raw:
        with ctx.wrap_socket(raw) as tls:
            tls.sendall(b"\0" * 64); data = tls.recv(1)
            out["raw_tls"] = "answered" if data else "closed"
except (OSError, ssl.SSLError) as err:
    out["raw_tls"] = "refused: " + type(err).__name__
print("RESULT", json.dumps(out), flush=True)
"""


@pytest.fixture
def other_user() -> Iterator[pwd.struct_passwd]:
    name = f"shc{uuid.uuid4().hex[:8]}"
    subprocess.run(["useradd", "-M", "-s", "/bin/false", name], check=True, timeout=30)
    try:
        yield pwd.getpwnam(name)
    finally:
        subprocess.run(["userdel", name], check=True, timeout=30)


def _listening(pids: set[int]) -> set[tuple[str, int]]:
    import psutil

    found = set()
    for pid in pids:
        try:
            conns = psutil.Process(pid).net_connections(kind="inet")
        except psutil.Error:
            continue
        found |= {(c.laddr.ip, c.laddr.port) for c in conns if c.status == "LISTEN"}
    return found


def test_another_os_user_cannot_submit_to_a_running_campaign(
    tmp_path: Path, other_user: pwd.struct_passwd
) -> None:
    import psutil

    (tmp_path / "long.toml").write_text(scenario_toml("long", duration_s=86400.0))
    path = tmp_path / "c.toml"
    path.write_text(  # realtime: the cell waits on the wall clock while we knock
        'name = "c"\nscenarios = ["long.toml"]\ncontrollers = ["pid"]\nmode = "realtime"\n'
        "rrd = false\n"
    )
    out = tmp_path / "out"
    campaign = subprocess.Popen(
        [
            *(sys.executable, "-m", "bench", "campaign", str(path), "--out", str(out)),
            *("--workers", "1", "--cell-timeout-s", "120", "--quiet"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env=env(),
        cwd=REPO,
    )
    marker = tmp_path / "pwned"
    try:
        address = None
        deadline = time.monotonic() + 120
        while address is None and time.monotonic() < deadline and campaign.poll() is None:
            text = (out / "dask.log").read_text() if (out / "dask.log").is_file() else ""
            match = re.search(r"bench campaign: scheduler at (tls://127\.0\.0\.1:\d+)", text)
            address = match.group(1) if match else None
            time.sleep(0.2)
        assert address is not None, "the campaign's cluster never ran its cell"
        tree = {campaign.pid, *(p.pid for p in psutil.Process(campaign.pid).children(True))}
        listening = _listening(tree)
        assert listening and all(ip == "127.0.0.1" for ip, _ in listening), listening
        # no HTTP: every port speaks TLS only (a plain request gets no HTTP answer)
        for _, port in listening:
            probe = subprocess.run(
                ["curl", "-s", "-m", "3", "-o", "/dev/null", "-w", "%{http_code}",
                 f"http://127.0.0.1:{port}/"],
                capture_output=True, text=True, timeout=30,
            )  # fmt: skip
            assert probe.stdout in ("000", ""), (port, probe.stdout)
        cfg = {
            "uid": other_user.pw_uid,
            "gid": other_user.pw_gid,
            "address": address,
            "marker": str(marker),
        }
        done = subprocess.run(
            [sys.executable, "-c", INTRUDER, json.dumps(cfg)],
            capture_output=True,
            text=True,
            timeout=120,
            env=env(),
        )
        assert done.returncode == 0, done.stderr[-3000:]
        result = json.loads(done.stdout.split("RESULT ", 1)[1])
        assert result["uid"] == other_user.pw_uid
        assert result["own_certificates"].startswith("refused"), result
        assert result["no_certificates"].startswith("refused"), result
        assert result["raw_tls"] != "answered", result
        assert not marker.exists()
    finally:
        if campaign.poll() is None:
            campaign.send_signal(signal.SIGINT)  # the campaign stops its cluster
        campaign.communicate(timeout=120)
